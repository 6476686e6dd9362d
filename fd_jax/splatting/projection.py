"""EWA projection of 3D Gaussians to screen space, culling, and the compositing's table.

Symbols (N Gaussians, an H x W image): means [N,3] world, quats [N,4] wxyz (normalised
here), scales [N,3] > 0 std devs, opacities [N] in [0,1], rgb [N,3] final colour;
viewmat [4,4] world-to-camera (OpenCV axes), K [3,3] pixels; pixel (u, v) has its centre
at (u + 0.5, v + 0.5). Float32 or float64 throughout (the dtype of `means`).

  * `project` -> `Projected`: mean2d [N,2] pixels, conic [N,3] (a, b, c) of
    [[a, b], [b, c]] = Sigma2d^-1, depth [N] camera z, extent [N,2] half extents in
    pixels of the alpha >= 1/255 box, visible [N] bool.
    Sigma2d = J W Sigma W^T J^T + eps2d I with the 1.3x FOV clamp (`FOV_CLAMP`) of
    tx/z, ty/z; culled when z < near, z > far, det <= 0, opacity < 1/255 or the box off
    screen. The box is opacity-aware: alpha = o exp(-q) >= 1/255 needs
    q <= log(255 o), so its half extent is sqrt(2 log(255 o) Sigma2d_xx) (at most the
    3.33-sigma box).
  * `attribute_table` -> [N + 1, NUM_ATTRS] per-Gaussian rows (mx, my, conic a b c,
    opacity (0 where culled), r g b, z); row N is an empty slot (opacity 0) that the
    tile lists of `fd_jax.splatting.binning` point to past their ends.

Pure jnp functions (`project` jitted, so an eager call compiles one program);
`fd_jax.splatting.rasterizer` composes them.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from fd_jax.splatting import gaussians as gs

__all__ = ["Projected", "project", "attribute_table", "ALPHA_MIN", "FOV_CLAMP", "NUM_ATTRS"]

ALPHA_MIN = 1.0 / 255.0  # Contributions below this are skipped.
FOV_CLAMP = 1.3  # tx/z, ty/z are clamped to 1.3x the half field of view.
NUM_ATTRS = 10  # Per-intersection attributes: mx, my, conic a b c, opacity, rgb, z.


class Projected(NamedTuple):
  mean2d: jax.Array  # [N, 2] pixels
  conic: jax.Array  # [N, 3] (a, b, c) of [[a, b], [b, c]] = Sigma2d^-1
  depth: jax.Array  # [N] camera z
  extent: jax.Array  # [N, 2] half extents (pixels) of the alpha >= 1/255 box
  visible: jax.Array  # [N] bool


@functools.partial(jax.jit, static_argnames=("width", "height"))
def project(means, quats, scales, opacities, viewmat, K, *, width: int, height: int,
            near: float = 0.01, far: float = 1e10, eps2d: float = 0.3) -> Projected:
  """EWA projection of 3D Gaussians to screen-space conics (see module docstring).

  Jitted (width and height static): an eager call compiles one program, not one per op.
  """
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


def attribute_table(proj: Projected, opacities, rgb):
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
