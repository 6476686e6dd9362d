"""Differentiable tile rasterizer for 3D Gaussians (3DGS / gsplat conventions).

Symbols (N Gaussians, H x W image, tiles of S x S pixels, T = ceil(H/S) * ceil(W/S)
tiles, P = S * S pixels per tile, M intersections (Gaussian, tile) pairs, C the
per-tile capacity):
  means [N,3] world, quats [N,4] wxyz (normalised here), scales [N,3] > 0 std devs,
  opacities [N] in [0,1], colors [N,3] final colour, or SH coefficients [N,(d+1)^2,3]
  when `sh_degree=d` (colour = max(SH(mean - camera centre) + 0.5, 0)).
  viewmat [4,4] world-to-camera (OpenCV axes), K [3,3] pixels; pixel (u, v) has its
  centre at (u + 0.5, v + 0.5).

Pipeline (all static shapes, one compile per shape and capacity):
  1. `project`: EWA splatting, Sigma2d = J W Sigma W^T J^T + eps2d I with the 1.3x FOV
     clamp of tx/z, ty/z; conic = Sigma2d^-1; culled when z < near, z > far,
     det <= 0 or the box that holds every pixel with alpha >= 1/255 is off screen.
     A Gaussian with any non-finite parameter (or colour) is culled too, with zero
     gradients; an empty scene renders the background.
     The box is opacity-aware: alpha = o exp(-q) >= 1/255 needs q <= log(255 o), so
     its half extent is sqrt(2 log(255 o) Sigma2d_xx) (at most the 3.33-sigma box).
  2. `bin_gaussians`: one intersection per (Gaussian, touched tile), at most
     `max_intersections`; sorted by (tile, depth rank), depth ranks from a stable
     sort of camera z. Each tile takes its first `tile_capacity` entries. With
     `max_visible` < N only the Gaussians that touch the image (at most that many, in
     index order) enter the sort. Dropped intersections (any capacity) are counted and
     returned, never silent.
  3. `_composite`: front-to-back compositing of all tiles in lock step, one Gaussian
     per loop step, with the 3DGS rules: skip q < 0 or alpha < 1/255,
     alpha = min(0.99, o exp(-q)), stop before the Gaussian that makes
     T (1 - alpha) <= 1e-4. The loop ends after the longest tile list or once every
     pixel has stopped. A custom VJP replays the same loop forward (no division by
     1 - alpha) with suffix sums obtained from the forward totals, so memory is
     O(pixels + Gaussians + intersections), never O(pixels x Gaussians).

On the CPU the binning, the compositing (both directions) and the SH colour run as
native custom calls (`fd_jax.splatting.native`, C++ compiled on first use) that compute
the same as the XLA code here (forward + backward ~4x faster); elsewhere, or with
FD_JAX_KERNELS=xla, the XLA code runs.

Outputs (`RasterOutput`): rgb [H,W,3] premultiplied composite over the background
(black when None); depth [H,W] EXPECTED camera-z depth normalised by alpha
(sum a_i T_i z_i / alpha, 0 where alpha < 1e-10); alpha [H,W] accumulated opacity;
overflow (int32, dropped intersections), num_intersections (int32, needed) and
max_tile_load (int32, longest tile list needed) for capacity planning.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

try:
  from jax.extend.core import concrete_or_error as _concrete_or_error
except ImportError:  # older jax
  _concrete_or_error = jax.core.concrete_or_error

from fd_jax.splatting import native
from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import sh as sh_lib

__all__ = [
    "RasterOutput",
    "Projected",
    "Capacity",
    "project",
    "plan_capacity",
    "rasterize",
    "render",
    "ALPHA_MIN",
    "ALPHA_MAX",
    "T_MIN",
]

ALPHA_MIN = 1.0 / 255.0  # Contributions below this are skipped.
ALPHA_MAX = 0.99  # Per-Gaussian opacity clamp.
T_MIN = 1e-4  # Stop before the Gaussian that makes transmittance <= T_MIN.
DEPTH_ALPHA_MIN = 1e-10  # Normalised depth is 0 where alpha is below this.
FOV_CLAMP = 1.3  # tx/z, ty/z are clamped to 1.3x the half field of view.
NUM_ATTRS = 10  # Per-intersection attributes: mx, my, conic a b c, opacity, rgb, z.
DEFAULT_TILE_SIZE = 8
_INT32_KEYS = 2**31  # (tile, rank) keys below this fit int32 (a constant, so tests can lower it).
UNROLL = 4  # Gaussian slots composited per loop iteration; tile capacities are multiples.


class RasterOutput(NamedTuple):
  rgb: jax.Array  # [H, W, 3]
  depth: jax.Array  # [H, W] expected depth / alpha
  alpha: jax.Array  # [H, W]
  overflow: jax.Array  # int32 []: intersections dropped by a capacity
  num_intersections: jax.Array  # int32 []: intersections the scene needs
  max_tile_load: jax.Array  # int32 []: longest per-tile list the scene needs


class Projected(NamedTuple):
  mean2d: jax.Array  # [N, 2] pixels
  conic: jax.Array  # [N, 3] (a, b, c) of [[a, b], [b, c]] = Sigma2d^-1
  depth: jax.Array  # [N] camera z
  extent: jax.Array  # [N, 2] half extents (pixels) of the alpha >= 1/255 box
  visible: jax.Array  # [N] bool


class Capacity(NamedTuple):
  max_intersections: int
  tile_capacity: int
  max_visible: int = 0  # Gaussians that touch the image; 0 = no limit (all N)


def project(means, quats, scales, opacities, viewmat, K, *, width: int, height: int,
            near: float = 0.01, far: float = 1e10, eps2d: float = 0.3) -> Projected:
  """EWA projection of 3D Gaussians to screen-space conics (see module docstring)."""
  dtype = means.dtype
  # Written per component ([N] arrays, 3x3 algebra unrolled): XLA:CPU runs batches of
  # tiny matrix products far slower than the fused elementwise loops this becomes.
  rw = [[viewmat[i, j] for j in range(3)] for i in range(3)]
  mx, my, mz = means[:, 0], means[:, 1], means[:, 2]
  x, y, z = (rw[i][0] * mx + rw[i][1] * my + rw[i][2] * mz + viewmat[i, 3] for i in range(3))
  in_depth = (z >= near) & (z <= far)
  # Culled Gaussians get z = 1 so that every expression (and gradient) stays finite.
  zs = jnp.where(in_depth, z, 1.0)
  fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]

  tan_fovx = 0.5 * width / fx
  tan_fovy = 0.5 * height / fy
  slack = FOV_CLAMP - 1.0
  lim_x_pos = (width - cx) / fx + slack * tan_fovx
  lim_x_neg = cx / fx + slack * tan_fovx
  lim_y_pos = (height - cy) / fy + slack * tan_fovy
  lim_y_neg = cy / fy + slack * tan_fovy
  tx = zs * jnp.clip(x / zs, -lim_x_neg, lim_x_pos)
  ty = zs * jnp.clip(y / zs, -lim_y_neg, lim_y_pos)

  # Sigma2d = J W R S (J W R S)^T: the 2x3 factor T = J W R S, then its Gram matrix.
  # R is written out rather than sliced from gs.quat_to_rotmat: the stacked [N, 3, 3]
  # and its transpose in the backward cost ~1.7x the projection's forward + backward.
  qw, qx, qy, qz = jnp.moveaxis(gs.normalize_quats(quats), -1, 0)
  r = [[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
       [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
       [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)]]
  s = [scales[:, 0], scales[:, 1], scales[:, 2]]
  wrs = [[(rw[i][0] * r[0][j] + rw[i][1] * r[1][j] + rw[i][2] * r[2][j]) * s[j]
          for j in range(3)] for i in range(3)]
  j00, j02 = fx / zs, -fx * tx / (zs * zs)
  j11, j12 = fy / zs, -fy * ty / (zs * zs)
  t0 = [j00 * wrs[0][j] + j02 * wrs[2][j] for j in range(3)]
  t1 = [j11 * wrs[1][j] + j12 * wrs[2][j] for j in range(3)]
  a = t0[0] * t0[0] + t0[1] * t0[1] + t0[2] * t0[2] + eps2d
  b = t0[0] * t1[0] + t0[1] * t1[1] + t0[2] * t1[2]
  c = t1[0] * t1[0] + t1[1] * t1[1] + t1[2] * t1[2] + eps2d
  det = a * c - b * b
  det_ok = det > 0
  inv_det = 1.0 / jnp.where(det_ok, det, 1.0)
  conic = jnp.stack([c * inv_det, -b * inv_det, a * inv_det], -1)
  mean2d = jnp.stack([fx * x / zs + cx, fy * y / zs + cy], -1)

  # Opacity-aware extent of the region where alpha can reach 1/255.
  o = jax.lax.stop_gradient(opacities)
  o_ok = o >= ALPHA_MIN
  q_max = jnp.log(jnp.maximum(o, ALPHA_MIN) / ALPHA_MIN)
  # A hair of slack covers rounding between Sigma2d and its inverse.
  ext_scale = jnp.sqrt(2.0 * q_max) * (1.0 + 1e-4) + 1e-3
  sg = jax.lax.stop_gradient
  extent = jnp.stack([ext_scale * jnp.sqrt(jnp.maximum(sg(a), 0.0)),
                      ext_scale * jnp.sqrt(jnp.maximum(sg(c), 0.0))], -1)
  m2 = sg(mean2d)
  on_screen = ((m2[:, 0] + extent[:, 0] > 0) & (m2[:, 0] - extent[:, 0] < width)
               & (m2[:, 1] + extent[:, 1] > 0) & (m2[:, 1] - extent[:, 1] < height))
  visible = in_depth & det_ok & o_ok & on_screen
  return Projected(mean2d.astype(dtype), conic.astype(dtype), z, extent, visible)


def _tile_grid(width: int, height: int, tile_size: int):
  return -(-width // tile_size), -(-height // tile_size)


def _tile_ranges(proj: Projected, width: int, height: int, tile_size: int):
  """Inclusive tile index ranges [N] x 4 and tile counts [N] per Gaussian."""
  ntx, nty = _tile_grid(width, height, tile_size)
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


def _count_stats(proj, width, height, tile_size, window=None):
  """(intersections, max per-tile load, Gaussians touching the image), int32 scalars.

  With `window` = (w, h): the maxima over every tile-aligned w x h window of the frame
  (the windows `fd_jax.completion.optimise` renders), as upper bounds: a window's
  intersections are at most the sum of its tiles' loads, and a Gaussian can touch it
  only if its tile rectangle meets the window's.
  """
  ntx, nty = _tile_grid(width, height, tile_size)
  t0, span, counts = _tile_ranges(proj, width, height, tile_size)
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


def _stable_argsort(z):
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


def _bin(proj: Projected, width: int, height: int, tile_size: int, max_intersections: int,
         tile_capacity: int, max_visible: int | None = None):
  """Sorted per-tile Gaussian lists.

  `tile_capacity` must be a multiple of UNROLL. With `max_visible` < N, the Gaussians
  that touch the image (in index order, at most `max_visible`) are gathered first, so
  the depth sort and the intersection list see only them (a window of a large scene:
  ~13 % of 1.6 M Gaussians); the lists are the same as without it.
  Returns gauss_idx [C, T] int32 (N marks an empty slot), the kept load per tile [T],
  the overflow count, the intersections needed and the largest load needed.
  """
  n = proj.depth.shape[0]
  ntx, nty = _tile_grid(width, height, tile_size)
  n_tiles = ntx * nty
  t0, span, counts = _tile_ranges(proj, width, height, tile_size)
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
  order = _stable_argsort(jnp.where(counts > 0, z, jnp.inf))
  rank = jnp.zeros((m,), jnp.int32).at[order].set(jnp.arange(m, dtype=jnp.int32))
  # One single-operand integer sort of (tile, depth rank) keys: XLA:CPU sorts a lone
  # integer array ~4x faster per element than a multi-operand or two-key sort.
  if n_tiles * m + 1 < _INT32_KEYS:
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


def _pixel_grid(ntx: int, nty: int, tile_size: int, dtype):
  """Pixel centres [T, P, 2] (x, y) of every tile, row-major tiles and pixels."""
  ty, tx = np.meshgrid(np.arange(nty), np.arange(ntx), indexing="ij")
  py, px = np.meshgrid(np.arange(tile_size), np.arange(tile_size), indexing="ij")
  gx = tx.reshape(-1, 1) * tile_size + px.reshape(1, -1) + 0.5
  gy = ty.reshape(-1, 1) * tile_size + py.reshape(1, -1) + 0.5
  return jnp.asarray(np.stack([gx, gy], -1), dtype)


def _alpha_terms(attr, pix):
  """Per (tile, pixel) quantities of one loop step; attr [T, 10], pix [T, P, 2]."""
  dx = pix[..., 0] - attr[:, 0:1]
  dy = pix[..., 1] - attr[:, 1:2]
  ca, cb, cc = attr[:, 2:3], attr[:, 3:4], attr[:, 4:5]
  q = 0.5 * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
  gauss = jnp.exp(-q)
  raw = attr[:, 5:6] * gauss
  alpha = jnp.minimum(raw, ALPHA_MAX)
  contributes = (q >= 0) & (alpha >= ALPHA_MIN)
  return dx, dy, gauss, raw, alpha, contributes


def _blend(alpha, contributes, trans, done):
  """The 3DGS stopping rule for one slot: (used, stopped, next T, weight a T) [T, P]."""
  contributes &= ~done
  next_t = trans * (1.0 - alpha)
  stop = contributes & (next_t <= T_MIN)
  use = contributes & ~stop
  w = jnp.where(use, alpha * trans, 0.0)
  return use, stop, next_t, w


def _forward_step(attr, pix, state):
  """Composites one Gaussian slot (attr [T, 10]) into the running state."""
  trans, acc_rgb, acc_z, done = state
  _, _, _, _, alpha, contributes = _alpha_terms(attr, pix)
  use, stop, next_t, w = _blend(alpha, contributes, trans, done)
  acc_rgb = acc_rgb + w[..., None] * attr[:, None, 6:9]
  acc_z = acc_z + w * attr[:, 9:10]
  trans = jnp.where(use, next_t, trans)
  return trans, acc_rgb, acc_z, done | stop


def _slot_block(table, gauss_idx, k, attrs=None):
  """The attributes [UNROLL, T, 10] of slots k .. k + UNROLL - 1 of every tile.

  A render gathers them per loop step (slots past the point where the loop stops are
  never read, and no [C, T, 10] copy is written: a 1200x680 render of 1.6 M Gaussians
  ~30 % faster). Under differentiation both loops read one [C, T, 10] gather, `attrs`,
  made once (measured ~10 % faster forward + backward than gathering twice per slot).
  """
  if attrs is not None:
    return jax.lax.dynamic_slice_in_dim(attrs, k, UNROLL, 0)
  return table[jax.lax.dynamic_slice_in_dim(gauss_idx, k, UNROLL, 0)]


def _forward_loop(table, gauss_idx, pix, loads, attrs=None):
  """Front-to-back compositing; returns acc_rgb [T,P,3], acc_z [T,P], t_final [T,P].

  Each loop iteration handles UNROLL consecutive slots so XLA fuses them into one
  pass over the per-pixel state (the capacity is a multiple of UNROLL).
  """
  n_tiles, n_pix = pix.shape[:2]
  dtype = table.dtype
  steps = jnp.max(loads)

  def cond(state):
    k, _, _, _, done = state
    return (k < steps) & ~jnp.all(done)

  def body(state):
    k, *carry = state
    block = _slot_block(table, gauss_idx, k, attrs)
    for u in range(UNROLL):
      carry = _forward_step(block[u], pix, carry)
    return (k + UNROLL, *carry)

  init = (jnp.int32(0), jnp.ones((n_tiles, n_pix), dtype),
          jnp.zeros((n_tiles, n_pix, 3), dtype), jnp.zeros((n_tiles, n_pix), dtype),
          jnp.zeros((n_tiles, n_pix), bool))
  _, trans, acc_rgb, acc_z, _ = jax.lax.while_loop(cond, body, init)
  return acc_rgb, acc_z, trans


def _attribute_table(proj: Projected, opacities, rgb):
  """The compositing's per-Gaussian attributes [N + 1, NUM_ATTRS]: mean2d, conic,
  opacity (0 where culled), rgb, depth; row N is an empty slot (opacity 0, contributes
  nothing)."""
  # The barrier asks for the columns before the concatenation (XLA:CPU had fused the SH
  # evaluation and the projection into it: 42 ms of a 576x320 forward). Measured after:
  # the compiled HLO keeps no barrier and the fusion still took 27 ms; what removed the
  # cost is the native SH kernel, whose output cannot fuse. Unverified whether it helps.
  columns = jax.lax.optimization_barrier((
      proj.mean2d, proj.conic, jnp.where(proj.visible, opacities, 0.0)[:, None], rgb,
      proj.depth[:, None]))
  table = jnp.concatenate(columns, -1)
  return jnp.concatenate([table, jnp.zeros((1, NUM_ATTRS), table.dtype)], 0)


@jax.custom_vjp
def _composite(table, gauss_idx, pix, loads):
  """table [N + 1, 10] per-Gaussian attributes (row N: an empty slot, opacity 0),
  gauss_idx [C, T] each tile's sorted list (N past its end), pix [T, P, 2].

  Runs the native kernels (`native`, XLA:CPU custom calls) or the XLA loops below, as
  `native.backend()` says when traced; both compute the same."""
  if native.backend() == "native":
    return native.forward(table, gauss_idx, pix, loads)
  return _forward_loop(table, gauss_idx, pix, loads)


def _composite_fwd(table, gauss_idx, pix, loads):
  if native.backend() == "native":
    out = native.forward(table, gauss_idx, pix, loads)
    return out, (table, gauss_idx, None, pix, loads, out)
  attrs = table[gauss_idx]  # [C, T, 10], read by both loops
  out = _forward_loop(table, gauss_idx, pix, loads, attrs)
  return out, (table, gauss_idx, attrs, pix, loads, out)


def _composite_bwd(res, cotangents):
  table, gauss_idx, attrs, pix, loads, outputs = res
  if attrs is None:  # the native forward ran; its backward sums into the rows itself
    return (native.backward(table, gauss_idx, pix, loads, outputs, cotangents),
            None, None, None)
  grads = _backward_loop(table, gauss_idx, attrs, pix, loads, outputs, cotangents)
  # grads [C, T, 10]: one row per slot, summed into the Gaussians the slots hold.
  return jnp.zeros_like(table).at[gauss_idx].add(grads), None, None, None


def _backward_loop(table, gauss_idx, attrs, pix, loads, outputs, cotangents):
  """The compositing's VJP as XLA loops: per-slot gradients [C, T, 10] of the table rows
  gauss_idx names (replays the forward; no division by T)."""
  acc_rgb, acc_z, t_final = outputs
  g_rgb, g_z, g_t = cotangents
  n_tiles, n_pix = pix.shape[:2]
  dtype = table.dtype
  steps = jnp.max(loads)
  # L = sum_i w_i s_i + g_t T_final with s_i = g_rgb . c_i + g_z z_i. The suffix
  # sum_{j>i} w_j s_j + g_t T_final equals `total` minus the running prefix.
  total = jnp.sum(g_rgb * acc_rgb, -1) + g_z * acc_z + g_t * t_final

  def cond(state):
    k, _, _, done, _ = state
    return (k < steps) & ~jnp.all(done)

  def step(attr, trans, prefix, done):
    dx, dy, gauss, raw, alpha, contributes = _alpha_terms(attr, pix)
    use, stop, next_t, w = _blend(alpha, contributes, trans, done)
    color = attr[:, None, 6:9]
    s = jnp.sum(g_rgb * color, -1) + g_z * attr[:, 9:10]
    prefix = prefix + w * s
    suffix = total - prefix
    g_alpha = jnp.where(use, trans * s - suffix / (1.0 - alpha), 0.0)
    g_raw = jnp.where(raw < ALPHA_MAX, g_alpha, 0.0)
    g_q = -g_raw * raw
    ca, cb, cc = attr[:, 2:3], attr[:, 3:4], attr[:, 4:5]
    per_pixel = (
        -g_q * (ca * dx + cb * dy),  # d mean x
        -g_q * (cc * dy + cb * dx),  # d mean y
        0.5 * g_q * dx * dx,  # d conic a
        g_q * dx * dy,  # d conic b
        0.5 * g_q * dy * dy,  # d conic c
        g_raw * gauss,  # d opacity
        w * g_rgb[..., 0], w * g_rgb[..., 1], w * g_rgb[..., 2],  # d colour
        w * g_z,  # d depth
    )
    grad_slot = jnp.stack([jnp.sum(v, axis=1) for v in per_pixel], -1)  # [T, 10]
    trans = jnp.where(use, next_t, trans)
    return trans, prefix, done | stop, grad_slot

  def body(state):
    k, trans, prefix, done, grads = state
    block = _slot_block(table, gauss_idx, k, attrs)
    out = []
    for u in range(UNROLL):
      trans, prefix, done, g = step(block[u], trans, prefix, done)
      out.append(g)
    grads = jax.lax.dynamic_update_slice_in_dim(grads, jnp.stack(out), k, 0)
    return k + UNROLL, trans, prefix, done, grads

  init = (jnp.int32(0), jnp.ones((n_tiles, n_pix), dtype), jnp.zeros((n_tiles, n_pix), dtype),
          jnp.zeros((n_tiles, n_pix), bool),
          jnp.zeros(gauss_idx.shape + (NUM_ATTRS,), dtype))
  return jax.lax.while_loop(cond, body, init)[-1]




_composite.defvjp(_composite_fwd, _composite_bwd)


def _concrete(x):
  """The concrete value of `x`: itself, or the primal of an eager autodiff tracer
  (jax.grad / vjp / jvp outside jit); None when abstract (inside jit, vmap, ...)."""
  if not isinstance(x, jax.core.Tracer):
    return x
  try:
    return _concrete_or_error(None, x)
  except jax.errors.ConcretizationTypeError:
    return None


def _rows_finite(x):
  """[N, k] -> [N] bool, every entry of the row finite. A min over int8: XLA:CPU reduces
  rows of bools (`all`) ~7x slower (19 vs 2.7 ms over [184320, 48])."""
  return jnp.min(jnp.isfinite(x).astype(jnp.int8), axis=-1) > 0


def _round_up(x: int, multiple: int) -> int:
  return max(multiple, -(-int(x) // multiple) * multiple)


@functools.lru_cache(maxsize=64)
def _jitted_counts(width, height, tile_size, near, far, eps2d, window):
  def counts(means, quats, scales, opacities, viewmat, K):
    proj = project(means, quats, scales, opacities, viewmat, K, width=width, height=height,
                   near=near, far=far, eps2d=eps2d)
    return _count_stats(proj, width, height, tile_size, window)
  return jax.jit(counts)


def plan_capacity(means, quats, scales, opacities, viewmat, K, *, width: int, height: int,
                  tile_size: int = DEFAULT_TILE_SIZE, near: float = 0.01, far: float = 1e10,
                  eps2d: float = 0.3, margin: float = 1.0,
                  window: tuple[int, int] | None = None) -> Capacity:
  """Capacities that hold this scene (times `margin`), rounded to buckets.

  The counting (projection, per-tile loads) is one jitted call, compiled once per
  image size and settings; only three totals come back to the host. Inputs must be
  concrete (outside jit). Rounding (intersections and visible Gaussians to multiples of
  4096, tile capacity to multiples of 32) lets scenes of similar size share one
  compiled rasterizer.
  `window` = (w, h): capacities for rendering any tile-aligned w x h window of the
  width x height frame instead (the camera's K shifted by a whole number of tiles, as
  `fd_jax.completion.optimise` crops), upper bounds from the frame's tile loads.
  """
  args = [jnp.asarray(v) for v in (means, quats, scales, opacities, viewmat, K)]
  dtype = args[0].dtype if jnp.issubdtype(args[0].dtype, jnp.floating) else jnp.float32
  args = [a.astype(dtype) for a in args]
  window = None if window is None else (int(window[0]), int(window[1]))
  counts = _jitted_counts(int(width), int(height), int(tile_size), float(near), float(far),
                          float(eps2d), window)
  total, load, visible = jax.device_get(counts(*args))
  return Capacity(_round_up(int(total) * margin + 1, 4096),
                  _round_up(int(load) * margin + 1, 32),
                  _round_up(int(visible) * margin + 1, 4096))


def rasterize(means, quats, scales, opacities, colors, viewmat, K, *, width: int, height: int,
              sh_degree: int | None = None, background=None, near: float = 0.01,
              far: float = 1e10, eps2d: float = 0.3, tile_size: int = DEFAULT_TILE_SIZE,
              tile_capacity: int | None = None,
              max_intersections: int | None = None,
              max_visible: int | None = None) -> RasterOutput:
  """Renders activated Gaussians; see the module docstring for shapes and rules.

  `tile_capacity` (max Gaussians per tile), `max_intersections` and `max_visible`
  (max Gaussians that touch the image; None or 0 = N) are static. When the first two
  are None all three are planned from the (concrete) inputs; inside jit pass them
  explicitly (e.g. from `plan_capacity` with a margin). Anything dropped is counted in
  `overflow`. `max_visible` well below N (a small view of a large scene) spares the
  depth sort and the binning the Gaussians off screen.
  """
  means = jnp.asarray(means)
  dtype = means.dtype if jnp.issubdtype(means.dtype, jnp.floating) else jnp.float32
  means = means.astype(dtype)
  n = means.shape[0]
  if means.ndim != 2 or means.shape[1] != 3:
    raise ValueError(f"means must be [N, 3], got {means.shape}")
  quats, scales, opacities, colors = (jnp.asarray(v, dtype) for v in
                                      (quats, scales, opacities, colors))
  viewmat, K = jnp.asarray(viewmat, dtype), jnp.asarray(K, dtype)
  for name, arr, shape in (("quats", quats, (n, 4)), ("scales", scales, (n, 3)),
                           ("opacities", opacities, (n,)), ("viewmat", viewmat, (4, 4)),
                           ("K", K, (3, 3))):
    if arr.shape != shape:
      raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
  if width <= 0 or height <= 0:
    raise ValueError(f"image size must be positive, got {width}x{height}")
  if sh_degree is None:
    if colors.shape != (n, 3):
      raise ValueError(f"colors must be [N, 3] when sh_degree is None, got {colors.shape}")
  if n == 0:  # nothing to draw: the background, zero alpha and depth
    bg = jnp.zeros(3, dtype) if background is None else jnp.asarray(background, dtype)
    zero = jnp.zeros((height, width), dtype)
    return RasterOutput(jnp.broadcast_to(bg, (height, width, 3)), zero, zero,
                        *(jnp.int32(0) for _ in range(3)))
  # A Gaussian with any non-finite parameter is culled (opacity 0). Its geometry is
  # replaced by finite stand-ins first, so no NaN reaches the image, and none reaches
  # the gradients either: `where` sends a zero cotangent to the replaced entries. The
  # colour (SH coefficients: the largest input, [N, 16, 3] at degree 3) is not copied:
  # its evaluated rgb is replaced instead, below. That costs one pass over the
  # coefficients, not three (copy forward, select backward), and is as safe: the
  # replaced rgb gets a zero cotangent, so the coefficients get 0 x (finite SH basis of
  # the replaced mean), and what the NaN puts into the basis' cotangent is stopped by
  # the mean's `where`.
  finite = (_rows_finite(means) & _rows_finite(quats) & _rows_finite(scales)
            & jnp.isfinite(opacities) & _rows_finite(colors.reshape(n, -1)))
  means = jnp.where(finite[:, None], means, 0.0)
  quats = jnp.where(finite[:, None], quats, jnp.array([1.0, 0.0, 0.0, 0.0], dtype))
  scales = jnp.where(finite[:, None], scales, 1.0)
  opacities = jnp.where(finite, opacities, 0.0)
  if tile_capacity is None or max_intersections is None:
    # Eager calls, including eager jax.grad / vjp (whose tracers carry concrete
    # primals), plan from the values; under jit the capacities must be given.
    concrete = [_concrete(v) for v in (means, quats, scales, opacities, viewmat, K)]
    if any(v is None for v in concrete):
      raise ValueError("rasterize under jit needs static tile_capacity and max_intersections; "
                       "get them once with fd_jax.plan_capacity(...)")
    plan = plan_capacity(*concrete, width=width, height=height, tile_size=tile_size,
                         near=near, far=far, eps2d=eps2d)
    tile_capacity = tile_capacity or plan.tile_capacity
    max_intersections = max_intersections or plan.max_intersections
    max_visible = max_visible or plan.max_visible
  # Whole unrolled blocks only: round the static capacity up.
  tile_capacity = _round_up(tile_capacity, UNROLL)

  proj = project(means, quats, scales, opacities, viewmat, K, width=width, height=height,
                 near=near, far=far, eps2d=eps2d)
  if sh_degree is None:
    rgb = colors
  else:
    cam_center = -viewmat[:3, :3].T @ viewmat[:3, 3]
    sh_to_color = native.sh_to_color if native.backend() == "native" else sh_lib.sh_to_color
    sh_lib.check_coeffs(sh_degree, colors)
    rgb = sh_to_color(sh_degree, colors, means - cam_center)
  rgb = jnp.where(finite[:, None], rgb, 0.0)
  ntx, nty = _tile_grid(width, height, tile_size)
  gauss_idx, loads, overflow, total, max_load = _bin(
      proj, width, height, tile_size, max_intersections, tile_capacity, max_visible)
  table = _attribute_table(proj, opacities, rgb)
  pix = _pixel_grid(ntx, nty, tile_size, dtype)
  acc_rgb, acc_z, t_final = _composite(table, gauss_idx, pix, loads)

  def to_image(x):  # [T, P, ...] -> [H, W, ...]
    rest = x.shape[2:]
    x = x.reshape((nty, ntx, tile_size, tile_size) + rest)
    x = jnp.moveaxis(x, 2, 1).reshape((nty * tile_size, ntx * tile_size) + rest)
    return x[:height, :width]

  alpha = 1.0 - to_image(t_final)
  rgb_img = to_image(acc_rgb)
  if background is not None:
    rgb_img = rgb_img + (1.0 - alpha)[..., None] * jnp.asarray(background, dtype)
  depth_sum = to_image(acc_z)
  has_alpha = alpha >= DEPTH_ALPHA_MIN
  depth = jnp.where(has_alpha, depth_sum / jnp.where(has_alpha, alpha, 1.0), 0.0)
  return RasterOutput(rgb_img, depth, alpha, overflow, total.astype(jnp.int32),
                      max_load.astype(jnp.int32))


def render(scene: gs.GaussianScene, camera, *, background=None, near: float = 0.01,
           far: float = 1e10, eps2d: float = 0.3, tile_size: int = DEFAULT_TILE_SIZE,
           tile_capacity: int | None = None, max_intersections: int | None = None,
           max_visible: int | None = None) -> RasterOutput:
  """Renders a `GaussianScene` through a `Camera`; invalid slots contribute nothing."""
  means, quats, scales, opacities, sh = gs.activated(scene)
  return rasterize(means, quats, scales, opacities, sh, camera.viewmat, camera.K,
                   width=camera.width, height=camera.height, sh_degree=scene.sh_degree,
                   background=background, near=near, far=far, eps2d=eps2d,
                   tile_size=tile_size, tile_capacity=tile_capacity,
                   max_intersections=max_intersections, max_visible=max_visible)
