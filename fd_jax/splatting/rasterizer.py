"""Differentiable tile rasterizer for 3D Gaussians (3DGS / gsplat conventions): the API.

Symbols (N Gaussians, H x W image, tiles of S x S pixels, T = ceil(H/S) * ceil(W/S)
tiles, P = S * S pixels per tile, M intersections (Gaussian, tile) pairs, C the
per-tile capacity):
  means [N,3] world, quats [N,4] wxyz (normalised here), scales [N,3] > 0 std devs,
  opacities [N] in [0,1], colors [N,3] final colour, or SH coefficients [N,(d+1)^2,3]
  when `sh_degree=d` (colour = max(SH(mean - camera centre) + 0.5, 0)).
  viewmat [4,4] world-to-camera (OpenCV axes), K [3,3] pixels; pixel (u, v) has its
  centre at (u + 0.5, v + 0.5).

`rasterize` (plain arrays) and `render` (a `GaussianScene` through a `Camera`) compose
three one-topic modules (all static shapes, one compile per shape and capacity):
  1. `fd_jax.splatting.projection`: `project`, EWA splatting, Sigma2d = J W Sigma W^T
     J^T + eps2d I with the 1.3x FOV clamp of tx/z, ty/z; conic = Sigma2d^-1; culled
     when z < near, z > far, det <= 0 or the opacity-aware box that holds every pixel
     with alpha >= 1/255 is off screen. A Gaussian with any non-finite parameter (or
     colour) is culled here too, with zero gradients; an empty scene renders the
     background. Then the per-Gaussian attribute table.
  2. `fd_jax.splatting.binning`: one intersection per (Gaussian, touched tile), at most
     `max_intersections`; sorted by (tile, depth rank), depth ranks from a stable sort
     of camera z. Each tile takes its first `tile_capacity` entries. With
     `max_visible` < N only the Gaussians that touch the image (at most that many, in
     index order) enter the sort. Dropped intersections (any capacity) are counted and
     returned, never silent. Also the counting behind `plan_capacity`.
  3. `fd_jax.splatting.compositing`: front-to-back compositing of all tiles in lock
     step with the 3DGS rules (skip q < 0 or alpha < 1/255, alpha = min(0.99,
     o exp(-q)), stop before the Gaussian that makes T (1 - alpha) <= 1e-4) and a
     custom VJP whose memory is O(pixels + Gaussians + intersections).

On the CPU the binning, the compositing (both directions) and the SH colour run as
native custom calls (`fd_jax.splatting.native`, C++ compiled on first use) that compute
the same as the XLA code (forward + backward ~4x faster); elsewhere, or with
FD_JAX_KERNELS=xla, the XLA code runs.

Outputs (`RasterOutput`): rgb [H,W,3] premultiplied composite over the background
(black when None); depth [H,W] EXPECTED camera-z depth normalised by alpha
(sum a_i T_i z_i / alpha, 0 where alpha < 1e-10); alpha [H,W] accumulated opacity;
overflow (int32, dropped intersections), num_intersections (int32, needed) and
max_tile_load (int32, longest tile list needed) for capacity planning.
`plan_capacity` -> `Capacity` (max_intersections, tile_capacity, max_visible): static
capacities that hold a scene. `Projected`, `project`, ALPHA_MIN, ALPHA_MAX and T_MIN are
re-exported from the modules above.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

try:
  from jax.extend.core import concrete_or_error as _concrete_or_error
except ImportError:  # older jax
  _concrete_or_error = jax.core.concrete_or_error

from fd_jax.splatting import binning
from fd_jax.splatting import compositing
from fd_jax.splatting import native
from fd_jax.splatting import projection
from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import sh as sh_lib
from fd_jax.splatting.compositing import ALPHA_MAX, T_MIN, UNROLL
from fd_jax.splatting.projection import ALPHA_MIN, Projected, project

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

DEPTH_ALPHA_MIN = 1e-10  # Normalised depth is 0 where alpha is below this.
DEFAULT_TILE_SIZE = 8


class RasterOutput(NamedTuple):
  rgb: jax.Array  # [H, W, 3]
  depth: jax.Array  # [H, W] expected depth / alpha
  alpha: jax.Array  # [H, W]
  overflow: jax.Array  # int32 []: intersections dropped by a capacity
  num_intersections: jax.Array  # int32 []: intersections the scene needs
  max_tile_load: jax.Array  # int32 []: longest per-tile list the scene needs


class Capacity(NamedTuple):
  max_intersections: int
  tile_capacity: int
  max_visible: int = 0  # Gaussians that touch the image; 0 = no limit (all N)


def _concrete(x):
  """The concrete value of `x`: itself, or the primal of an eager autodiff tracer
  (jax.grad / vjp / jvp outside jit); None when abstract (inside jit, vmap, ...)."""
  if not isinstance(x, jax.core.Tracer):
    return x
  try:
    return _concrete_or_error(None, x)
  except jax.errors.ConcretizationTypeError:
    return None


@jax.jit
def _rows_finite(x):
  """[N, k] -> [N] bool, every entry of the row finite. A min over int8: XLA:CPU reduces
  rows of bools (`all`) ~7x slower (19 vs 2.7 ms over [184320, 48])."""
  return jnp.min(jnp.isfinite(x).astype(jnp.int8), axis=-1) > 0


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
  counts = binning.jitted_counts(int(width), int(height), int(tile_size), float(near),
                                 float(far), float(eps2d), window)
  total, load, visible = jax.device_get(counts(*args))
  return Capacity(binning.round_up(int(total) * margin + 1, 4096),
                  binning.round_up(int(load) * margin + 1, 32),
                  binning.round_up(int(visible) * margin + 1, 4096))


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
  tile_capacity = binning.round_up(tile_capacity, UNROLL)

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
  ntx, nty = binning.tile_grid(width, height, tile_size)
  gauss_idx, loads, overflow, total, max_load = binning.bin_gaussians(
      proj, width, height, tile_size, max_intersections, tile_capacity, max_visible)
  table = projection.attribute_table(proj, opacities, rgb)
  pix = compositing.pixel_grid(ntx, nty, tile_size, dtype)
  acc_rgb, acc_z, t_final = compositing.composite(table, gauss_idx, pix, loads)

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
