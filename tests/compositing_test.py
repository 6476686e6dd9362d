"""Tests of fd_jax.splatting.compositing on hand-made tile lists: the forward against a
per-pixel scalar loop (numpy, float64), the custom VJP against autodiff of a plain jnp
loop, on both kernel paths (XLA loops and native custom calls)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fd_jax.splatting import compositing
from fd_jax.splatting import native

TILE = 4  # two 4x4 tiles side by side: an 8 x 4 image
EMPTY = 6  # row N of the table: the empty slot
# Rows: mx, my, conic a, b, c, opacity, r, g, b, z.
TABLE = np.array([
    [1.3, 1.7, 0.8, 0.1, 0.6, 0.7, 0.9, 0.2, 0.1, 2.0],
    # Opaque and wide: their alpha reaches the 0.99 clamp and pixels stop behind them.
    [2.2, 0.9, 0.05, 0.0, 0.05, 0.999, 0.1, 0.8, 0.3, 2.5],
    [4.1, 2.2, 0.05, 0.0, 0.05, 0.999, 0.2, 0.3, 0.9, 3.0],
    [3.9, 1.8, 0.05, 0.005, 0.05, 0.999, 0.6, 0.6, 0.1, 3.5],
    [0.7, 3.1, -0.3, 0.0, 0.2, 0.8, 0.5, 0.5, 0.5, 4.0],  # not positive definite: q < 0 skipped
    [5.5, 2.5, 0.05, 0.0, 0.05, 0.003, 0.9, 0.9, 0.9, 4.5],  # alpha < 1/255: skipped
    [0.0] * 10,
])
LISTS = [[0, 1, 4, 2, 3, 5], [2, 1, 3, 5]]  # depth-sorted per tile
CAPACITY = 8  # a multiple of compositing.UNROLL


def _operands(dtype):
  gauss_idx = np.full((CAPACITY, len(LISTS)), EMPTY, np.int32)
  for t, ids in enumerate(LISTS):
    gauss_idx[:len(ids), t] = ids
  loads = np.array([len(ids) for ids in LISTS], np.int32)
  pix = compositing.pixel_grid(len(LISTS), 1, TILE, dtype)
  return jnp.asarray(TABLE, dtype), jnp.asarray(gauss_idx), pix, jnp.asarray(loads)


def _scalar_reference(pix):
  """The 3DGS rules, one pixel and one Gaussian at a time (float64); also how often each
  rule fired."""
  pix = np.asarray(pix, np.float64)
  n_tiles, n_pix = pix.shape[:2]
  rgb, z, trans = np.zeros((n_tiles, n_pix, 3)), np.zeros((n_tiles, n_pix)), np.ones(
      (n_tiles, n_pix))
  fired = dict(stop=0, negative_q=0, faint=0, clamp=0)
  for t, ids in enumerate(LISTS):
    for p in range(n_pix):
      tr = 1.0
      for g in ids:
        mx, my, a, b, c, o = TABLE[g, :6]
        dx, dy = pix[t, p, 0] - mx, pix[t, p, 1] - my
        q = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
        alpha = min(0.99, o * math.exp(-q))
        fired["clamp"] += o * math.exp(-q) > 0.99
        if q < 0 or alpha < 1.0 / 255.0:
          fired["negative_q" if q < 0 else "faint"] += 1
          continue
        if tr * (1.0 - alpha) <= 1e-4:
          fired["stop"] += 1
          break
        rgb[t, p] += alpha * tr * TABLE[g, 6:9]
        z[t, p] += alpha * tr * TABLE[g, 9]
        tr *= 1.0 - alpha
      trans[t, p] = tr
  return (rgb, z, trans), fired


def _jnp_reference(table, pix):
  """The same rules as a plain differentiable jnp loop (no custom VJP)."""
  outs = []
  for t, ids in enumerate(LISTS):
    px, py = pix[t, :, 0], pix[t, :, 1]
    trans = jnp.ones_like(px)
    rgb, z = jnp.zeros(px.shape + (3,), px.dtype), jnp.zeros_like(px)
    done = jnp.zeros(px.shape, bool)
    for g in ids:
      row = table[g]
      dx, dy = px - row[0], py - row[1]
      q = 0.5 * (row[2] * dx * dx + row[4] * dy * dy) + row[3] * dx * dy
      alpha = jnp.minimum(0.99, row[5] * jnp.exp(-q))
      ok = (q >= 0) & (alpha >= 1.0 / 255.0) & ~done
      next_t = trans * (1.0 - alpha)
      stop = ok & (next_t <= 1e-4)
      weight = jnp.where(ok & ~stop, alpha * trans, 0.0)
      rgb = rgb + weight[:, None] * row[6:9]
      z = z + weight * row[9]
      trans = jnp.where(ok & ~stop, next_t, trans)
      done = done | stop
    outs.append((rgb, z, trans))
  return tuple(jnp.stack([o[i] for o in outs]) for i in range(3))


def _loss(outputs, weights):
  return sum(jnp.sum(o * w) for o, w in zip(outputs, weights))


@pytest.mark.parametrize("backend", ["xla", "native"])
def test_composite_follows_the_3dgs_rules_and_its_vjp_is_autodiffs(monkeypatch, backend):
  monkeypatch.setenv("FD_JAX_KERNELS", backend)
  assert native.backend() == backend
  with jax.enable_x64(True):
    table, gauss_idx, pix, loads = _operands(jnp.float64)
    want, fired = _scalar_reference(pix)
    # Every rule is exercised: early stops, q < 0, alpha < 1/255 and the 0.99 clamp.
    assert all(n > 0 for n in fired.values()), fired
    assert fired["stop"] < pix.shape[0] * pix.shape[1]
    got = jax.jit(compositing.composite)(table, gauss_idx, pix, loads)
    for name, a, b in zip(("acc_rgb", "acc_z", "t_final"), got, want):
      assert a.shape == b.shape, name
      np.testing.assert_allclose(np.asarray(a), b, rtol=1e-12, atol=1e-14, err_msg=name)
    rng = np.random.default_rng(0)
    weights = tuple(jnp.asarray(rng.uniform(-1.0, 1.0, o.shape)) for o in want)
    grad = jax.jit(jax.grad(lambda tb: _loss(
        compositing.composite(tb, gauss_idx, pix, loads), weights)))(table)
    expected = jax.grad(lambda tb: _loss(_jnp_reference(tb, pix), weights))(table)
  assert np.abs(np.asarray(expected)[:EMPTY]).max() > 0.1
  np.testing.assert_allclose(np.asarray(grad), np.asarray(expected), rtol=1e-9, atol=1e-12)
  np.testing.assert_array_equal(np.asarray(grad)[EMPTY], 0.0)  # the empty slot


def test_pixel_grid_is_row_major_tiles_of_pixel_centres():
  pix = np.asarray(compositing.pixel_grid(3, 2, 2, jnp.float32))
  assert pix.shape == (6, 4, 2) and pix.dtype == np.float32
  np.testing.assert_array_equal(pix[0], [[0.5, 0.5], [1.5, 0.5], [0.5, 1.5], [1.5, 1.5]])
  np.testing.assert_array_equal(pix[4, 0], [2.5, 2.5])  # tile (x 1, y 1) starts at (2, 2)
