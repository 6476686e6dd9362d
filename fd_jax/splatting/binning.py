"""Tile binning: which Gaussians each screen tile composites, in depth order, and the
counts that size those lists (the internals of `rasterizer.plan_capacity`).

Symbols (N Gaussians, an H x W image in tiles of S x S pixels, ntx = ceil(W/S),
nty = ceil(H/S), T = ntx * nty tiles in row-major order, M intersections = (Gaussian,
touched tile) pairs, C the per-tile capacity, `proj` a `projection.Projected`):
  * `tile_grid` -> (ntx, nty).
  * `tile_ranges` -> t0 [N,2] int32 first tile (x, y), span [N,2] int32 tiles covered
    per axis, counts [N] int32 tiles touched (0 when culled): the tiles whose pixel
    centres meet a Gaussian's alpha >= 1/255 box.
  * `count_stats` -> (intersections, max per-tile load, Gaussians touching the image),
    int32 scalars, for the frame or as upper bounds over every tile-aligned window.
  * `stable_argsort`: a stable argsort of float depths as one single-operand sort.
  * `bin_gaussians` -> gauss_idx [C,T] int32 (each tile's list sorted by camera z with
    ties in index order; N marks an empty slot), kept loads [T] int32, overflow int32
    (intersections dropped by any capacity, never silent), intersections needed, longest
    list needed. On the CPU the native kernel (`fd_jax.splatting.native.bin_gaussians`)
    builds the same lists by counting; elsewhere, or with FD_JAX_KERNELS=xla, the sorts
    here run.
  * `jitted_counts(width, height, tile_size, near, far, eps2d, window)`: the jitted
    projection + `count_stats`, cached per settings; `round_up` the capacity buckets.

Pure jnp functions; jit only in the `jitted_counts` factory.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from fd_jax.splatting import native
from fd_jax.splatting import projection

__all__ = ["tile_grid", "tile_ranges", "count_stats", "stable_argsort", "bin_gaussians",
           "jitted_counts", "round_up", "INT32_KEYS"]

INT32_KEYS = 2**31  # (tile, rank) keys below this fit int32 (a constant, so tests can lower it).


def tile_grid(width: int, height: int, tile_size: int):
  return -(-width // tile_size), -(-height // tile_size)


@functools.partial(jax.jit, static_argnums=(1, 2, 3))
def tile_ranges(proj: projection.Projected, width: int, height: int, tile_size: int):
  """Inclusive tile index ranges [N] x 4 and tile counts [N] per Gaussian (jitted; the
  sizes static)."""
  ntx, nty = tile_grid(width, height, tile_size)
  m2 = jax.lax.stop_gradient(proj.mean2d)
  # Pixel centres u + 0.5 inside [m - e, m + e]  <=>  u in [m - e - 0.5, m + e - 0.5].
  big = 4.0 * (width + height + tile_size)
  lo = jnp.clip(jnp.ceil(m2 - proj.extent - 0.5), -big, big)
  hi = jnp.clip(jnp.floor(m2 + proj.extent - 0.5), -big, big)
  lo = jnp.maximum(lo, 0.0).astype(jnp.int32)
  hi = jnp.minimum(hi, jnp.array([width - 1, height - 1], hi.dtype)).astype(jnp.int32)
  nonempty = jnp.all(hi >= lo, axis=-1) & proj.visible
  t0 = lo // tile_size
  t1 = jnp.minimum(hi // tile_size, jnp.array([ntx - 1, nty - 1], jnp.int32))
  span = jnp.maximum(t1 - t0 + 1, 0)
  counts = jnp.where(nonempty, span[:, 0] * span[:, 1], 0).astype(jnp.int32)
  return t0, span, counts


def _window_tiles(width, height, tile_size, window):
  """(window width, height in tiles; largest origin x, y in tiles) of the tile-aligned
  windows of size `window` = (w, h) pixels inside a width x height frame."""
  cw, ch = window
  return (-(-cw // tile_size), -(-ch // tile_size),
          max((width - cw) // tile_size, 0), max((height - ch) // tile_size, 0))


def count_stats(proj, width, height, tile_size, window=None):
  """(intersections, max per-tile load, Gaussians touching the image), int32 scalars.

  With `window` = (w, h): the maxima over every tile-aligned w x h window of the frame
  (the windows `fd_jax.completion.optimise` renders), as upper bounds: a window's
  intersections are at most the sum of its tiles' loads, and a Gaussian can touch it
  only if its tile rectangle meets the window's.
  """
  ntx, nty = tile_grid(width, height, tile_size)
  t0, span, counts = tile_ranges(proj, width, height, tile_size)
  on = (counts > 0).astype(jnp.int32)

  def rect_sum(x0, y0, x1, y1, nx, ny):
    """Per cell of an ny x nx grid: how many of the [x0, x1) x [y0, y1) rectangles hold
    it (a 2D difference array)."""
    x0, x1 = jnp.clip(x0, 0, nx), jnp.clip(x1, 0, nx)
    y0, y1 = jnp.clip(y0, 0, ny), jnp.clip(y1, 0, ny)
    diff = jnp.zeros((ny + 1, nx + 1), jnp.int32)
    diff = diff.at[y0, x0].add(on).at[y0, x1].add(-on).at[y1, x0].add(-on).at[y1, x1].add(on)
    return jnp.cumsum(jnp.cumsum(diff, 0), 1)[:ny, :nx]

  x0, y0 = t0[:, 0], t0[:, 1]
  x1, y1 = x0 + span[:, 0], y0 + span[:, 1]
  load = rect_sum(x0, y0, x1, y1, ntx, nty)
  if window is None:
    return jnp.sum(counts), jnp.max(load), jnp.sum(on)
  wx, wy, ox, oy = _window_tiles(width, height, tile_size, window)
  # Intersections: the largest sum of loads over a wx x wy block (summed-area table).
  sat = jnp.pad(jnp.cumsum(jnp.cumsum(load, 0), 1), ((1, 0), (1, 0)))
  bx, by = min(wx, ntx), min(wy, nty)
  block = (sat[by:by + oy + 1, bx:bx + ox + 1] - sat[:oy + 1, bx:bx + ox + 1]
           - sat[by:by + oy + 1, :ox + 1] + sat[:oy + 1, :ox + 1])
  # Touching: the window at origin o meets [x0, x1) iff x0 - wx < o < x1.
  touch = rect_sum(x0 - wx + 1, y0 - wy + 1, x1, y1, ox + 1, oy + 1)
  return jnp.max(block), jnp.max(load), jnp.max(touch)


def stable_argsort(z):
  """`jnp.argsort(z, stable=True)` of a float [m] without NaNs, as int32.

  float32: one single-operand int64 sort of (order-preserving bits of z, index) keys,
  ~4x faster on XLA:CPU than argsort's two-operand sort and the same permutation (ties
  keep index order; -0.0 sorts before +0.0, which camera depths past `near` never are).
  float64 (gradient checks) has no room for the index beside its bits: argsort."""
  m = z.shape[0]
  if z.dtype != jnp.float32:
    return jnp.argsort(z, stable=True).astype(jnp.int32)
  bits = jax.lax.bitcast_convert_type(z, jnp.int32)
  # Negative floats order backwards as ints: flip their magnitude bits.
  bits = bits ^ ((bits >> 31) & jnp.int32(0x7FFFFFFF))
  with jax.enable_x64(True):
    key = (bits.astype(jnp.int64) << 32) | jnp.arange(m, dtype=jnp.int64)
    return (jnp.sort(key) & jnp.int64(0xFFFFFFFF)).astype(jnp.int32)


def bin_gaussians(proj: projection.Projected, width: int, height: int, tile_size: int,
                  max_intersections: int, tile_capacity: int, max_visible: int | None = None):
  """Sorted per-tile Gaussian lists.

  `tile_capacity` must be a multiple of `compositing.UNROLL`. With `max_visible` < N,
  the Gaussians that touch the image (in index order, at most `max_visible`) are gathered
  first, so the depth sort and the intersection list see only them (a window of a large
  scene: ~13 % of 1.6 M Gaussians); the lists are the same as without it.
  Returns gauss_idx [C, T] int32 (N marks an empty slot), the kept load per tile [T],
  the overflow count, the intersections needed and the largest load needed.
  """
  n = proj.depth.shape[0]
  ntx, nty = tile_grid(width, height, tile_size)
  n_tiles = ntx * nty
  t0, span, counts = tile_ranges(proj, width, height, tile_size)
  if native.backend() == "native":  # the same lists, by counting (no sort)
    return native.bin_gaussians(
        t0, span, counts, proj.depth, ntx=ntx, n_tiles=n_tiles, tile_capacity=tile_capacity,
        max_intersections=max_intersections, max_visible=max_visible)
  total = jnp.sum(counts)
  z = jax.lax.stop_gradient(proj.depth)
  if max_visible and max_visible < n:
    # Index order is kept, so the stable depth sort below breaks ties as without it.
    (ids,) = jnp.nonzero(counts > 0, size=max_visible, fill_value=n)
    ids = ids.astype(jnp.int32)
    real = ids < n
    safe = jnp.minimum(ids, n - 1)
    t0, span, z = t0[safe], span[safe], z[safe]
    counts = jnp.where(real, counts[safe], 0)
  else:
    ids = jnp.arange(n, dtype=jnp.int32)
  m = ids.shape[0]
  kept = jnp.sum(counts)  # total minus what max_visible dropped
  ends = jnp.cumsum(counts)
  starts = ends - counts
  j = jnp.arange(max_intersections, dtype=jnp.int32)
  g = jnp.repeat(jnp.arange(m, dtype=jnp.int32), counts, total_repeat_length=max_intersections)
  used = j < kept
  local = j - starts[g]
  wx = jnp.maximum(span[g, 0], 1)
  tile = (t0[g, 1] + local // wx) * ntx + (t0[g, 0] + local % wx)
  order = stable_argsort(jnp.where(counts > 0, z, jnp.inf))
  rank = jnp.zeros((m,), jnp.int32).at[order].set(jnp.arange(m, dtype=jnp.int32))
  # One single-operand integer sort of (tile, depth rank) keys: XLA:CPU sorts a lone
  # integer array ~4x faster per element than a multi-operand or two-key sort.
  if n_tiles * m + 1 < INT32_KEYS:
    key = jnp.sort(jnp.where(used, tile * m + rank[g], n_tiles * m))
    tile_sorted, rank_sorted = key // m, key % m
  else:  # Too many (tile, rank) pairs for an int32 key: an int64 one.
    with jax.enable_x64(True):
      key = jnp.sort(jnp.where(used, tile.astype(jnp.int64) * m + rank[g],
                               jnp.int64(n_tiles) * m))
      tile_sorted, rank_sorted = (key // m).astype(jnp.int32), (key % m).astype(jnp.int32)
  gauss_sorted = ids[order[jnp.minimum(rank_sorted, m - 1)]]
  tile_ids = jnp.arange(n_tiles, dtype=jnp.int32)
  tile_start = jnp.searchsorted(tile_sorted, tile_ids, side="left").astype(jnp.int32)
  tile_end = jnp.searchsorted(tile_sorted, tile_ids, side="right").astype(jnp.int32)
  load = tile_end - tile_start
  slot = jnp.arange(tile_capacity, dtype=jnp.int32)[:, None]
  pos = tile_start[None, :] + slot
  taken = slot < load[None, :]
  gauss_idx = jnp.where(taken, gauss_sorted[jnp.minimum(pos, max_intersections - 1)], n)
  dropped_tile = jnp.sum(jnp.maximum(load - tile_capacity, 0))
  overflow = dropped_tile + jnp.maximum(kept - max_intersections, 0) + (total - kept)
  return (gauss_idx, jnp.minimum(load, tile_capacity), overflow.astype(jnp.int32), total,
          jnp.max(load))


def round_up(x: int, multiple: int) -> int:
  """`x` rounded up to a multiple of `multiple`, at least `multiple` (capacity buckets)."""
  return max(multiple, -(-int(x) // multiple) * multiple)


@functools.lru_cache(maxsize=64)
def jitted_counts(width, height, tile_size, near, far, eps2d, window):
  """The jitted (projection + `count_stats`) of a scene, one per image size and settings."""
  def counts(means, quats, scales, opacities, viewmat, K):
    proj = projection.project(means, quats, scales, opacities, viewmat, K, width=width,
                              height=height, near=near, far=far, eps2d=eps2d)
    return count_stats(proj, width, height, tile_size, window)
  return jax.jit(counts)
