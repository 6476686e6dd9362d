"""Image metrics: PSNR (optionally masked) and SSIM.

  Images float [H, W, 3] in [0, 1]; masks bool [H, W] (pixels that count).
  SSIM: Gaussian window (11 taps, sigma 1.5), K1 = 0.01, K2 = 0.03, data range 1,
  'valid' filtering as in the original SSIM paper, channels averaged; computed on the
  host (numpy and OpenCV), PSNR jitted.
"""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["psnr", "ssim", "ssim_map"]


def psnr(a, b, mask=None) -> jax.Array:
  """10 log10(1 / MSE) over the (masked) pixels; NaN for an empty mask."""
  return _psnr(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32),
               None if mask is None else jnp.asarray(mask, bool))


# Jitted (one program per image shape and mask or none): op by op, one 1200x680 view's
# PSNR took ~0.3 s of dispatch and unfused passes; jitted, a few ms.
@jax.jit
def _psnr(a, b, mask):
  err = (a - b) ** 2
  if mask is None:
    mse = jnp.mean(err)
  else:
    m = jnp.asarray(mask, jnp.float32)[..., None]
    count = jnp.sum(m) * err.shape[-1]
    mse = jnp.where(count > 0, jnp.sum(err * m) / jnp.maximum(count, 1.0), jnp.nan)
  return -10.0 * jnp.log10(jnp.maximum(mse, 1e-12))


def _gaussian_window(size: int = 11, sigma: float = 1.5) -> np.ndarray:
  x = np.arange(size) - (size - 1) / 2
  g = np.exp(-0.5 * (x / sigma) ** 2)
  return (g / g.sum()).astype(np.float32)


def _filter(x: np.ndarray, w: np.ndarray) -> np.ndarray:
  """Separable 'valid' filter of [H, W, C] (or [H, W]) float32 with the 1-D window w.

  On the host with OpenCV's separable filter, the 'same' output cropped to the windows
  that lie inside the image (the border rule then never matters). SSIM is a host metric:
  with XLA:CPU's convolution one 1200x680 view's SSIM took ~2 s, with OpenCV ~0.1 s.
  """
  r = (w.shape[0] - 1) // 2
  y = cv2.sepFilter2D(np.ascontiguousarray(x, np.float32), cv2.CV_32F, w, w,
                      borderType=cv2.BORDER_REFLECT)
  y = y.reshape(x.shape)  # OpenCV drops a trailing channel axis of 1
  return y[r:x.shape[0] - r, r:x.shape[1] - r]


def ssim_map(a, b, *, k1: float = 0.01, k2: float = 0.03) -> np.ndarray:
  """Per-pixel SSIM [H-10, W-10, C] (valid region)."""
  a = np.asarray(a, np.float32)
  b = np.asarray(b, np.float32)
  w = _gaussian_window()
  mu_a, mu_b = _filter(a, w), _filter(b, w)
  saa = _filter(a * a, w) - mu_a ** 2
  sbb = _filter(b * b, w) - mu_b ** 2
  sab = _filter(a * b, w) - mu_a * mu_b
  c1, c2 = np.float32(k1 ** 2), np.float32(k2 ** 2)
  return ((2 * mu_a * mu_b + c1) * (2 * sab + c2)) / ((mu_a ** 2 + mu_b ** 2 + c1) *
                                                       (saa + sbb + c2))


def ssim(a, b, mask=None) -> float:
  """Mean SSIM (11x11 Gaussian window, sigma 1.5, the standard constants).

  With `mask [H, W]` bool, the mean is over the windows lying wholly inside the mask
  (NaN when there is none).
  """
  m = ssim_map(a, b)
  if mask is None:
    return float(np.mean(m, dtype=np.float64))
  k = _gaussian_window().shape[0]
  inside = np.asarray(mask, np.float32)
  box = np.ones((k,), np.float32)
  whole = _filter(inside, box) >= k * k - 0.5  # every pixel of the window in the mask
  count = int(whole.sum())
  if count == 0:
    return float("nan")
  return float(np.mean(np.mean(m, -1, dtype=np.float64)[whole]))
