"""Tests for fd_jax.completion.losses: L1, 3DGS's SSIM against skimage and a 2-D reference,
L1 + D-SSIM gradients against finite differences, and the name -> factory registry."""

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import test_util as jtu
from skimage.metrics import structural_similarity

from fd_jax.completion import losses
from fd_jax.errors import UserError


def _pair(shape, seed):
  rng = np.random.default_rng(seed)
  a = rng.uniform(size=shape).astype(np.float32)
  b = np.clip(a + 0.2 * rng.normal(size=shape), 0, 1).astype(np.float32)
  return a, b


def _reference_ssim_map_zero_padded(a, b):
  """3DGS's definition written directly: the 2-D 11x11 Gaussian window (sigma 1.5) as an
  outer product, applied at every pixel to the image zero padded by 5, in float64."""
  g = np.exp(-0.5 * ((np.arange(11) - 5.0) / 1.5) ** 2)
  g /= g.sum()
  w2 = np.outer(g, g)
  h, wd, _ = a.shape

  def filt(x):
    p = np.pad(x, ((5, 5), (5, 5), (0, 0)))
    out = np.zeros_like(x)
    for i in range(11):
      for j in range(11):
        out += w2[i, j] * p[i:i + h, j:j + wd]
    return out

  a, b = a.astype(np.float64), b.astype(np.float64)
  ma, mb = filt(a), filt(b)
  va, vb, cab = filt(a * a) - ma ** 2, filt(b * b) - mb ** 2, filt(a * b) - ma * mb
  c1, c2 = 0.01 ** 2, 0.03 ** 2
  return (2 * ma * mb + c1) * (2 * cab + c2) / ((ma ** 2 + mb ** 2 + c1) * (va + vb + c2))


@pytest.mark.parametrize("shape", [(24, 30, 3), (17, 40, 3)])
def test_ssim_interior_matches_skimage(shape):
  """Away from the 5 px border, where the padding does not reach, 3DGS's SSIM map is
  skimage's Gaussian-weighted SSIM with population covariances."""
  a, b = _pair(shape, shape[1])
  _, full = structural_similarity(a.astype(np.float64), b.astype(np.float64),
                                  gaussian_weights=True, sigma=1.5,
                                  use_sample_covariance=False, data_range=1.0,
                                  channel_axis=-1, full=True)
  ours = np.asarray(losses.ssim_map_3dgs(jnp.asarray(a), jnp.asarray(b)))
  assert ours.shape == shape
  np.testing.assert_allclose(ours[5:-5, 5:-5], full[5:-5, 5:-5], atol=3e-5)


@pytest.mark.parametrize("shape", [(24, 30, 3), (9, 7, 3)])
def test_ssim_map_matches_a_zero_padded_2d_reference(shape):
  a, b = _pair(shape, 3)
  ref = _reference_ssim_map_zero_padded(a, b)
  np.testing.assert_allclose(np.asarray(losses.ssim_map_3dgs(a, b)), ref, atol=3e-5)
  assert float(losses.ssim_3dgs(a, b)) == pytest.approx(ref.mean(), abs=3e-6)
  assert float(losses.ssim_3dgs(a, a)) == pytest.approx(1.0, abs=1e-6)


def test_l1_and_l1_dssim_values():
  a, b = _pair((12, 14, 3), 5)
  l1 = np.mean(np.abs(a.astype(np.float64) - b))
  ssim = _reference_ssim_map_zero_padded(a, b).mean()
  assert float(losses.l1(a, b)) == pytest.approx(l1, abs=1e-6)
  for w in (0.0, 0.2, 1.0):
    want = (1 - w) * l1 + w * (1 - ssim)
    assert float(losses.l1_dssim(a, b, ssim_weight=w)) == pytest.approx(want, abs=3e-6)
  # Jitted (as inside the step) and eager agree.
  fn = losses.make_loss(types.SimpleNamespace(loss="l1_dssim", ssim_weight=0.2))
  assert float(jax.jit(fn)(a, b)) == pytest.approx(float(fn(a, b)), abs=1e-6)


def test_l1_dssim_gradients_match_finite_differences():
  """Float64, a tiny image in general position (|render - target| far from 0, where L1
  has its kink), both orders of derivatives through both modes."""
  rng = np.random.default_rng(0)
  with jax.enable_x64(True):
    target = jnp.asarray(rng.uniform(0.2, 0.8, (7, 8, 3)))
    sign = np.where(rng.uniform(size=(7, 8, 3)) < 0.5, -1.0, 1.0)
    render = target + jnp.asarray(sign * rng.uniform(0.05, 0.15, (7, 8, 3)))
    assert render.dtype == jnp.float64
    f = lambda r: losses.l1_dssim(r, target, ssim_weight=0.2)
    jtu.check_grads(f, (render,), order=2, modes=("fwd", "rev"), eps=1e-5, atol=1e-6,
                    rtol=1e-5)
    # The SSIM term is what carries the structure: its gradient is not L1's.
    g_ssim = jax.grad(lambda r: losses.ssim_3dgs(r, target))(render)
    jtu.check_grads(lambda r: losses.ssim_3dgs(r, target), (render,), order=1,
                    modes=("rev",), eps=1e-5, atol=1e-6, rtol=1e-5)
    assert float(jnp.max(jnp.abs(g_ssim))) > 0


def test_unknown_loss_is_a_user_error_listing_the_known_ones():
  with pytest.raises(UserError, match=r"unknown optimise.loss 'l3'.*'l1', 'l1_dssim'"):
    losses.check_loss_name("l3")
  with pytest.raises(UserError, match="register_loss"):
    losses.make_loss(types.SimpleNamespace(loss="nope", ssim_weight=0.2))


def test_register_loss_adds_a_factory():
  calls = []

  def factory(settings):
    calls.append(settings)
    return lambda r, t: jnp.mean((r - t) ** 2)

  losses.register_loss("test_l2", factory)
  try:
    a, b = _pair((6, 5, 3), 1)
    settings = types.SimpleNamespace(loss="test_l2", ssim_weight=0.2)
    fn = losses.make_loss(settings)
    assert calls == [settings]
    assert float(fn(a, b)) == pytest.approx(np.mean((a - b.astype(np.float64)) ** 2), abs=1e-6)
  finally:
    del losses.LOSSES["test_l2"]


def test_losses_and_optimizers_are_kinds_of_the_one_backend_registry():
  from fd_jax import backends  # pylint: disable=g-import-not-at-top
  from fd_jax.completion import optimise  # pylint: disable=g-import-not-at-top
  assert backends.registered("loss") is losses.LOSSES
  assert backends.registered("optimizer") is optimise.OPTIMIZERS
  assert {"loss", "optimizer"} <= set(backends.REGISTRY_KINDS)
  assert backends.FIELDS["loss"] == "optimise.loss"
  factory = lambda settings: losses.l1
  backends.register("loss", "test_via_backends", factory)
  try:
    assert losses.LOSSES["test_via_backends"] is factory
    losses.check_loss_name("test_via_backends")  # known now
    with pytest.raises(UserError, match="loss backend 'test_via_backends' is already registered"):
      losses.register_loss("test_via_backends", factory)
    losses.register_loss("test_via_backends", factory, overwrite=True)
    with pytest.raises(UserError, match="loss backend 'l1' is already registered"):
      backends.register("loss", "l1", factory)  # built-in names are protected too
  finally:
    del losses.LOSSES["test_via_backends"]
