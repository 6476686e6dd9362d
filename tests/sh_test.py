"""Tests for fd_jax.splatting.sh against the numpy reference and basic SH properties."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_rasterizer as ref

from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import sh as sh_lib

N = 256

_eval = jax.jit(sh_lib.eval_sh, static_argnums=0)
_color = jax.jit(sh_lib.sh_to_color, static_argnums=0)


def _random(seed=0, scale=1.0):
  """[N, 16, 3] coefficients (enough for every degree) and non-unit directions."""
  rng = np.random.default_rng(seed)
  coeffs = rng.normal(size=(N, 16, 3)).astype(np.float32)
  dirs = (rng.normal(size=(N, 3)) * rng.uniform(0.1, 10.0, (N, 1)) * scale).astype(np.float32)
  return coeffs, dirs


def _unit(d):
  d = np.asarray(d, np.float64)
  return d / np.linalg.norm(d, axis=-1, keepdims=True)


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_eval_sh_matches_reference(degree):
  """Random coefficients, non-unit directions: matches the reference on unit dirs."""
  coeffs, dirs = _random(degree)
  k = (degree + 1) ** 2
  want = ref.eval_sh(degree, coeffs[:, :k], _unit(dirs))  # reference expects unit dirs
  np.testing.assert_allclose(_eval(degree, coeffs, dirs), want, rtol=1e-5, atol=1e-5)
  # Extra coefficients beyond (degree + 1)^2 are ignored.
  trimmed = np.zeros_like(coeffs)
  trimmed[:, :k] = coeffs[:, :k]
  np.testing.assert_allclose(_eval(degree, trimmed, dirs), want, rtol=1e-5, atol=1e-5)


def test_eval_sh_direction_scale_invariant():
  """Only the direction of `dirs` matters."""
  coeffs, dirs = _random(5)
  np.testing.assert_allclose(_eval(3, coeffs, dirs), _eval(3, coeffs, dirs * 37.0),
                             rtol=1e-5, atol=1e-5)


def test_degree1_sign_convention():
  """3DGS convention: Y1 terms are -C1 y, C1 z, -C1 x."""
  c1 = 0.4886025119029199
  coeffs = np.zeros((N, 16, 3), np.float32)
  coeffs[:, 1, 0] = 1.0  # -y
  coeffs[:, 2, 1] = 1.0  # +z
  coeffs[:, 3, 2] = 1.0  # -x
  dirs = np.zeros((N, 3), np.float32)
  dirs[:, :] = [1.0, 2.0, -2.0]  # unit (1, 2, -2) / 3
  out = np.asarray(_eval(1, coeffs, dirs))
  np.testing.assert_allclose(out[0], [-c1 * 2 / 3, c1 * -2 / 3, -c1 / 3], rtol=1e-6)


def _fibonacci_sphere(n):
  i = np.arange(n) + 0.5
  z = 1 - 2 * i / n
  r = np.sqrt(1 - z * z)
  phi = np.pi * (1 + 5 ** 0.5) * i
  return np.stack([r * np.cos(phi), r * np.sin(phi), z], -1).astype(np.float32)


@jax.jit
def _basis(dirs):
  """[16, M] values of the 16 basis functions (channel 0 of one-hot coefficients)."""
  def one(k):
    c = jnp.zeros((dirs.shape[0], 16, 3)).at[:, k, 0].set(1.0)
    return sh_lib.eval_sh(3, c, dirs)[:, 0]
  return jax.vmap(one)(jnp.arange(16))


def test_basis_is_orthonormal_on_sphere():
  """Independent check of the constants: 4 pi mean(Y_i Y_j) over the sphere = delta_ij."""
  pts = _fibonacci_sphere(8192)
  y = np.asarray(_basis(pts), np.float64)
  gram = 4 * np.pi * (y @ y.T) / pts.shape[0]
  np.testing.assert_allclose(gram, np.eye(16), atol=2e-3)


def test_sh_to_color_offset_and_clamp():
  """sh_to_color = max(SH + 0.5, 0); large negative SH gives exactly 0."""
  coeffs, dirs = _random(7)
  coeffs = coeffs * 2.0
  want = np.maximum(ref.eval_sh(3, coeffs, _unit(dirs)) + 0.5, 0.0)
  got = np.asarray(_color(3, coeffs, dirs))
  np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
  assert np.any(got == 0.0) and np.all(got >= 0.0)
  assert np.any(got > 1.0)  # no clamp at 1


def test_degree0_independent_of_direction():
  """Degree 0: SH_C0 * dc + 0.5 whatever the direction (including a zero direction)."""
  coeffs, dirs = _random(8)
  coeffs = coeffs * 0.5
  a = np.asarray(_color(0, coeffs, dirs))
  b = np.asarray(_color(0, coeffs, np.zeros_like(dirs)))
  c = np.asarray(_color(0, coeffs, -dirs))
  np.testing.assert_array_equal(a, b)
  np.testing.assert_array_equal(a, c)
  np.testing.assert_allclose(a, np.maximum(gs.sh_dc_to_rgb(coeffs[:, 0]), 0), rtol=1e-6)
  # Only the DC coefficient matters.
  only_dc = np.zeros((N, 1, 3), np.float32)
  only_dc[:, 0] = coeffs[:, 0]
  np.testing.assert_allclose(sh_lib.sh_to_color(0, only_dc, dirs), a, rtol=1e-6)


def test_colors_round_trip_through_dc():
  """A degree-0 scene made from colours renders those colours."""
  rgb = np.random.default_rng(9).uniform(0, 1, (10, 3))
  scene = gs.make_scene(means=np.zeros((10, 3)), colors=rgb)
  np.testing.assert_allclose(sh_lib.sh_to_color(0, scene.sh, jnp.ones((10, 3))), rgb,
                             atol=1e-6)


@pytest.mark.parametrize("degree,shape", [
    (1, (4, 1, 3)),  # too few coefficients
    (3, (4, 9, 3)),
    (2, (4, 9, 4)),  # wrong channel count
    (0, (4, 3)),  # missing coefficient axis
    (0, (4, 1, 3, 1)),
])
def test_sh_to_color_wrong_shape_raises(degree, shape):
  with pytest.raises(ValueError):
    sh_lib.sh_to_color(degree, jnp.zeros(shape), jnp.ones((4, 3)))


@pytest.mark.parametrize("degree", [-1, 4])
def test_sh_to_color_bad_degree_raises(degree):
  with pytest.raises(ValueError):
    sh_lib.sh_to_color(degree, jnp.zeros((4, 16, 3)), jnp.ones((4, 3)))


def test_zero_direction_finite_value_and_gradient():
  """A zero direction behaves like +z and has finite gradients."""
  coeffs, dirs = _random(10)
  dirs[:8] = 0.0

  @jax.jit
  @functools.partial(jax.grad, argnums=(0, 1))
  def grads(c, d):
    return jnp.sum(sh_lib.sh_to_color(3, c, d) ** 2)

  gc, gd = grads(coeffs, dirs)
  assert np.all(np.isfinite(gc)) and np.all(np.isfinite(gd))
  assert np.any(np.asarray(gd[8:]) != 0)
  plus_z = dirs.copy()
  plus_z[:8] = [0.0, 0.0, 1.0]
  np.testing.assert_allclose(_color(3, coeffs, dirs)[:8], _color(3, coeffs, plus_z)[:8],
                             rtol=1e-6)


def test_eval_sh_rejects_too_few_coefficients():
  """Indexing past K would be clamped silently by JAX; it must be an error instead."""
  with pytest.raises(ValueError, match="degree 3"):
    sh_lib.eval_sh(3, jnp.ones((2, 4, 3)), jnp.ones((2, 3)))
