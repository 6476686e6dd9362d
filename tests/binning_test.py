"""Tests of fd_jax.splatting.binning: the tile lists against a brute-force numpy build on
both kernel paths, the window capacity bounds, the stable depth sort and the int64 keys."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from rasterizer_test import random_scene

from fd_jax.splatting import binning
from fd_jax.splatting import native
from fd_jax.splatting import projection
from fd_jax.splatting import rasterizer as rast

KEYS = ("means", "quats", "scales", "opacities", "viewmat", "K")


def _brute_force_lists(t0, span, counts, z, ntx, n_tiles):
  """Per tile: the Gaussians whose tile rectangle holds it, by (camera z, index)."""
  lists = [[] for _ in range(n_tiles)]
  for g in np.argsort(z, kind="stable"):
    if counts[g] == 0:
      continue
    for ty in range(t0[g, 1], t0[g, 1] + span[g, 1]):
      for tx in range(t0[g, 0], t0[g, 0] + span[g, 0]):
        lists[ty * ntx + tx].append(g)
  return lists


@pytest.mark.parametrize("backend", ["xla", "native"])
@pytest.mark.parametrize("tile_capacity", [256, 8])  # 8: the longest lists are cut
def test_bin_gaussians_matches_a_brute_force_build(monkeypatch, backend, tile_capacity):
  monkeypatch.setenv("FD_JAX_KERNELS", backend)
  assert native.backend() == backend
  width, height, tile = 40, 24, 8
  s = random_scene(5, 300, width, height)
  s["means"][::9, 2] = s["means"][4, 2]  # depth ties: index order must break them
  proj = projection.project(*(jnp.asarray(s[k], jnp.float32) for k in KEYS), width=width,
                            height=height)
  ntx, nty = binning.tile_grid(width, height, tile)
  assert (ntx, nty) == (5, 3)
  t0, span, counts = (np.asarray(v) for v in binning.tile_ranges(proj, width, height, tile))
  want = _brute_force_lists(t0, span, counts, np.asarray(proj.depth), ntx, ntx * nty)
  gauss_idx, loads, overflow, total, max_load = jax.jit(lambda p: binning.bin_gaussians(
      p, width, height, tile, 8192, tile_capacity))(proj)
  gauss_idx = np.asarray(gauss_idx)
  assert gauss_idx.shape == (tile_capacity, ntx * nty)
  for t, ids in enumerate(want):
    kept = ids[:tile_capacity]
    np.testing.assert_array_equal(gauss_idx[:len(kept), t], kept, err_msg=f"tile {t}")
    np.testing.assert_array_equal(gauss_idx[len(kept):, t], 300)  # N: empty slots
    assert int(loads[t]) == len(kept)
  assert int(total) == int(counts.sum()) == sum(map(len, want))
  assert int(max_load) == max(map(len, want))
  assert int(overflow) == sum(max(len(ids) - tile_capacity, 0) for ids in want)
  assert (int(overflow) > 0) == (tile_capacity == 8)


def test_window_plan_bounds_every_tile_aligned_window():
  width, height, cw, ch = 64, 48, 29, 20  # windows of 4 x 3 tiles, the last ones partial
  s = random_scene(13, 300, width, height, scale_range=(0.03, 0.3))
  args = [jnp.asarray(s[k], jnp.float32) for k in
          ("means", "quats", "scales", "opacities", "viewmat", "K")]
  proj = projection.project(*args, width=width, height=height)
  bound = [int(v) for v in binning.count_stats(proj, width, height, 8, (cw, ch))]
  frame = [int(v) for v in binning.count_stats(proj, width, height, 8)]
  worst = [0, 0, 0]
  for oy in range(0, height - ch + 1, 8):
    for ox in range(0, width - cw + 1, 8):
      K = np.array(s["K"], np.float32)
      K[0, 2] -= ox
      K[1, 2] -= oy
      p = projection.project(*args[:5], jnp.asarray(K), width=cw, height=ch)
      worst = [max(w, int(v)) for w, v in zip(worst, binning.count_stats(p, cw, ch, 8))]
  assert all(b >= w for b, w in zip(bound, worst)), (bound, worst)
  assert bound[0] < frame[0] and bound[2] < frame[2]  # tighter than the whole frame's
  # Loose by what partial tiles and shared Gaussians add, not by much.
  assert bound[0] <= 1.5 * worst[0] and bound[2] <= 1.5 * worst[2], (bound, worst)


@pytest.mark.parametrize("kind", ["spread", "ties", "culled"])
def test_stable_argsort_is_numpys_stable_argsort(kind):
  # The depth order: one int64 sort of (z bits, index) keys must give exactly the stable
  # permutation, ties in index order (lifted views tie often), negative and inf depths.
  rng = np.random.default_rng(3)
  z = {"spread": rng.uniform(-2.0, 5.0, 5000),
       "ties": np.round(rng.uniform(0.0, 3.0, 5000), 1),
       "culled": np.where(rng.uniform(size=5000) < 0.3, np.inf, rng.uniform(0.01, 1.0, 5000))
       }[kind].astype(np.float32)
  order = jax.jit(binning.stable_argsort)(jnp.asarray(z))
  assert order.dtype == jnp.int32
  np.testing.assert_array_equal(np.asarray(order), np.argsort(z, kind="stable"))


def test_int64_keys_give_the_same_lists(monkeypatch):
  # Large frames (tiles x Gaussians >= 2^31) sort int64 (tile, rank) keys; lowering the
  # threshold sends this small scene down that branch: the same image, bit for bit.
  # (The XLA binning's branch: the native kernels bin without sort keys.)
  monkeypatch.setenv("FD_JAX_KERNELS", "xla")
  s = random_scene(5, 300, 40, 24)
  kw = dict(tile_capacity=256, max_intersections=8192)
  args = [jnp.asarray(s[k], jnp.float32) for k in
          ("means", "quats", "scales", "opacities", "colors", "viewmat", "K")]
  render = lambda: rast.rasterize(*args, width=40, height=24, **kw)  # eager: traced anew
  small = render()
  monkeypatch.setattr(binning, "INT32_KEYS", 1)
  large = render()
  for name in ("rgb", "alpha", "depth", "num_intersections", "max_tile_load", "overflow"):
    np.testing.assert_array_equal(np.asarray(getattr(large, name)),
                                  np.asarray(getattr(small, name)), err_msg=name)
