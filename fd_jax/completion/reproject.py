"""Re-projecting the input view into a new view through the scene's depth.

  A new view's observed pixels could be taken from the scene's own render, but that
  only repeats what the splats already show (and how they blur). Where the input view
  I0 saw the same surface, a backward warp of I0 is a better target: for every pixel
  of the new view, its rendered depth gives a 3-D point; the point is projected into
  I0 and I0 is sampled there (bilinear). A pixel is `valid` when the point lands
  inside I0, in front of its camera, and agrees with I0's depth at all four samples
  (relative tolerance), so samples never mix across a depth edge or an occlusion.
  With `cubic`, pixels whose whole 4x4 neighbourhood is consistent use Catmull-Rom
  interpolation instead (sharper: 36 vs 34.5 dB for a 20 degree warp of the demo).

  Shapes: images [H, W, 3] float32; depths [H, W] camera z in metres; cameras are
  `fd_jax.render.camera.Camera` (world-to-camera viewmats, pixel centres at +0.5). Source
  and target may have different sizes and intrinsics.
"""

from __future__ import annotations

import jax.numpy as jnp

from fd_jax.completion import predictor
from fd_jax.render import camera as camera_lib

__all__ = ["backward_warp"]


def backward_warp(src_image, src_depth, src_cam: camera_lib.Camera, dst_depth,
                  dst_cam: camera_lib.Camera, *, rel_tol: float = 0.02, cubic: bool = True):
  """Samples `src_image` at the pixels of `dst_cam` whose depth is `dst_depth`.

  Returns:
    warped [H_dst, W_dst, 3] (zero where invalid) and valid [H_dst, W_dst] bool.
  """
  src_image = jnp.asarray(src_image, jnp.float32)
  src_depth = jnp.asarray(src_depth, jnp.float32)
  dst_depth = jnp.asarray(dst_depth, jnp.float32)
  # Target pixels -> world -> source camera.
  pts = predictor.unproject(dst_depth, dst_cam)  # [H, W, 3] in the target camera
  r, t = dst_cam.viewmat[:3, :3], dst_cam.viewmat[:3, 3]
  world = (pts - t) @ r  # R^T (x - t), row-wise
  rs, ts = src_cam.viewmat[:3, :3], src_cam.viewmat[:3, 3]
  xs = world @ rs.T + ts
  z = xs[..., 2]
  in_front = z > 1e-6
  zs = jnp.where(in_front, z, 1.0)
  # Continuous pixel coordinates with pixel centres at integers (array indices).
  u = src_cam.fx * xs[..., 0] / zs + src_cam.cx - 0.5
  v = src_cam.fy * xs[..., 1] / zs + src_cam.cy - 0.5
  h, w = src_depth.shape
  eps = 1e-3  # pixel centres on the border land at 0 or w - 1 up to rounding
  inside = (u >= -eps) & (u <= w - 1 + eps) & (v >= -eps) & (v <= h - 1 + eps)
  u0 = jnp.clip(jnp.floor(u), 0, max(w - 2, 0)).astype(jnp.int32)
  v0 = jnp.clip(jnp.floor(v), 0, max(h - 2, 0)).astype(jnp.int32)
  u1, v1 = jnp.minimum(u0 + 1, w - 1), jnp.minimum(v0 + 1, h - 1)
  fu = jnp.clip(u - u0, 0.0, 1.0)[..., None]
  fv = jnp.clip(v - v0, 0.0, 1.0)[..., None]
  corners = ((v0, u0), (v0, u1), (v1, u0), (v1, u1))
  consistent = in_front & inside & (dst_depth > 0)
  for cv, cu in corners:
    d = src_depth[cv, cu]
    consistent &= jnp.abs(d - z) <= rel_tol * z
  top = src_image[v0, u0] * (1 - fu) + src_image[v0, u1] * fu
  bottom = src_image[v1, u0] * (1 - fu) + src_image[v1, u1] * fu
  warped = top * (1 - fv) + bottom * fv
  if cubic:
    # Catmull-Rom (Keys, a = -0.5) over the 4x4 neighbourhood where all 16 samples
    # are inside and depth-consistent; bilinear elsewhere.
    wu, wv = _keys_weights(fu[..., 0]), _keys_weights(fv[..., 0])
    cub = jnp.zeros_like(warped)
    all16 = consistent & (u >= 1) & (u <= w - 2) & (v >= 1) & (v <= h - 2)
    for i in range(4):
      vi = jnp.clip(v0 - 1 + i, 0, h - 1)
      for j in range(4):
        uj = jnp.clip(u0 - 1 + j, 0, w - 1)
        all16 &= jnp.abs(src_depth[vi, uj] - z) <= rel_tol * z
        cub = cub + (wv[i] * wu[j])[..., None] * src_image[vi, uj]
    warped = jnp.where(all16[..., None], jnp.clip(cub, 0.0, 1.0), warped)
  return jnp.where(consistent[..., None], warped, 0.0), consistent


def _keys_weights(f):
  """Catmull-Rom weights of the samples at offsets -1, 0, 1, 2 for a fraction f."""
  f2, f3 = f * f, f * f * f
  return (-0.5 * f3 + f2 - 0.5 * f, 1.5 * f3 - 2.5 * f2 + 1.0,
          -1.5 * f3 + 2.0 * f2 + 0.5 * f, 0.5 * f3 - 0.5 * f2)
