"""PSNR and SSIM against a direct numpy/scipy implementation of the same definitions."""

import numpy as np
import pytest
from scipy import ndimage

from fd_jax.evaluation import metrics


def _window():
  x = np.arange(11) - 5.0
  g = np.exp(-0.5 * (x / 1.5) ** 2)
  return g / g.sum()


def _reference_ssim_map(a, b):
  """Wang et al. 2004 with an 11-tap Gaussian (sigma 1.5), K1 0.01, K2 0.03, range 1."""
  a, b = a.astype(np.float64), b.astype(np.float64)
  w = _window()

  def filt(x):  # separable, then keep the 'valid' part (windows wholly inside)
    y = ndimage.correlate1d(ndimage.correlate1d(x, w, axis=0, mode="constant"), w, axis=1,
                            mode="constant")
    return y[5:-5, 5:-5]

  out = []
  for c in range(a.shape[-1]):
    x, y = a[..., c], b[..., c]
    mx, my = filt(x), filt(y)
    sxx, syy, sxy = filt(x * x) - mx ** 2, filt(y * y) - my ** 2, filt(x * y) - mx * my
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    out.append((2 * mx * my + c1) * (2 * sxy + c2) / ((mx ** 2 + my ** 2 + c1) * (sxx + syy + c2)))
  return np.stack(out, -1)


@pytest.mark.parametrize("shape", [(24, 30, 3), (40, 17, 3)])
def test_ssim_matches_a_scipy_reference(shape):
  rng = np.random.default_rng(shape[1])
  a = rng.uniform(size=shape).astype(np.float32)
  b = np.clip(a + 0.15 * rng.normal(size=shape), 0, 1).astype(np.float32)
  ref = _reference_ssim_map(a, b)
  np.testing.assert_allclose(np.asarray(metrics.ssim_map(a, b)), ref, atol=2e-5)
  assert float(metrics.ssim(a, b)) == pytest.approx(ref.mean(), abs=2e-6)
  assert float(metrics.ssim(a, a)) == pytest.approx(1.0, abs=1e-6)


def test_masked_ssim_averages_the_windows_inside_the_mask():
  rng = np.random.default_rng(1)
  a = rng.uniform(size=(30, 36, 3)).astype(np.float32)
  b = np.clip(a + 0.2 * rng.normal(size=a.shape), 0, 1).astype(np.float32)
  mask = np.zeros((30, 36), bool)
  mask[3:25, 10:33] = True
  ref = _reference_ssim_map(a, b).mean(-1)  # [20, 26]: window centres 5..24, 5..30
  inside = np.zeros_like(ref, bool)
  for i in range(ref.shape[0]):
    for j in range(ref.shape[1]):
      inside[i, j] = mask[i:i + 11, j:j + 11].all()
  assert float(metrics.ssim(a, b, mask)) == pytest.approx(ref[inside].mean(), abs=2e-6)
  assert float(metrics.ssim(a, b, np.ones((30, 36), bool))) == pytest.approx(ref.mean(), abs=2e-6)
  assert np.isnan(float(metrics.ssim(a, b, np.zeros((30, 36), bool))))


def test_psnr_with_and_without_a_mask_matches_numpy():
  rng = np.random.default_rng(2)
  a = rng.uniform(size=(12, 10, 3)).astype(np.float32)
  b = rng.uniform(size=(12, 10, 3)).astype(np.float32)
  mask = rng.uniform(size=(12, 10)) > 0.6
  mse = np.mean((a.astype(np.float64) - b) ** 2)
  assert float(metrics.psnr(a, b)) == pytest.approx(-10 * np.log10(mse), rel=1e-5)
  mse_m = np.mean(((a.astype(np.float64) - b) ** 2)[mask])
  assert float(metrics.psnr(a, b, mask)) == pytest.approx(-10 * np.log10(mse_m), rel=1e-5)
