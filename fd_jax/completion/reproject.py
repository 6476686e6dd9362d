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

  A pure rotation between the two cameras (same centre) needs no depth at all: the map
  is the homography K_dst R K_src^-1 (`rotation_homography`, `warp_rotation` with
  OpenCV's bicubic warp), the exact reference wherever I0 saw the scene.

  Shapes: images [H, W, 3] float32; depths [H, W] camera z in metres; cameras are
  `fd_jax.splatting.camera.Camera` (world-to-camera viewmats, pixel centres at +0.5). Source
  and target may have different sizes and intrinsics.
"""

from __future__ import annotations

import cv2
import jax.numpy as jnp
import numpy as np

from fd_jax.completion import predictor
from fd_jax.splatting import camera as camera_lib

__all__ = ["backward_warp", "rotation_homography", "warp_rotation", "unseen_by"]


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


def rotation_homography(src_cam: camera_lib.Camera, dst_cam: camera_lib.Camera) -> np.ndarray:
  """[3, 3] float64 map of src pixels to dst pixels for cameras with one centre, in
  OpenCV's pixel convention (pixel i's centre at i): T(-0.5) K_dst R K_src^-1 T(+0.5),
  R = R_dst R_src^T. Raises ValueError when the camera centres differ."""
  v_src, v_dst = (np.asarray(c.viewmat, np.float64) for c in (src_cam, dst_cam))
  centre = lambda v: -v[:3, :3].T @ v[:3, 3]
  if not np.allclose(centre(v_src), centre(v_dst), atol=1e-6):
    raise ValueError("rotation_homography needs cameras with one centre (a pure rotation)")
  rot = v_dst[:3, :3] @ v_src[:3, :3].T
  shift = lambda d: np.array([[1.0, 0, d], [0, 1.0, d], [0, 0, 1.0]])
  k_src, k_dst = (np.asarray(c.K, np.float64) for c in (src_cam, dst_cam))
  return shift(-0.5) @ k_dst @ rot @ np.linalg.inv(k_src) @ shift(0.5)


def warp_rotation(image: np.ndarray, src_cam: camera_lib.Camera,
                  dst_cam: camera_lib.Camera) -> tuple[np.ndarray, np.ndarray]:
  """I0 seen from `dst_cam` (same centre): the bicubic homography warp [H', W', 3]
  (clipped to [0, 1], 0 outside I0) and `seen` [H', W'] bool, the pixels whose whole
  bicubic footprint lies inside I0."""
  h = rotation_homography(src_cam, dst_cam)
  size = (dst_cam.width, dst_cam.height)
  warped = cv2.warpPerspective(np.asarray(image, np.float32), h, size, flags=cv2.INTER_CUBIC,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0)
  # The 4x4 bicubic support reaches 2 px: a source pixel counts as inside when it is at
  # least 2 px from I0's edge, so no border value leaks into a `seen` pixel.
  inside = np.zeros(np.asarray(image).shape[:2], np.uint8)
  inside[2:-2, 2:-2] = 1
  seen = cv2.warpPerspective(inside, h, size, flags=cv2.INTER_NEAREST,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
  return np.clip(warped, 0.0, 1.0), seen


def unseen_by(seen_cams, cam: camera_lib.Camera) -> np.ndarray:
  """Pixels [H, W] bool of `cam` whose rays no camera of `seen_cams` sees (numpy).

  Only for cameras sharing `cam`'s centre (pure rotations), where "seen" does not
  depend on depth: a pixel's ray is seen by a camera when it lands in front of it and
  inside its image. The pipeline bounds the Gaussians a schedule can add with it.
  """
  rays = np.asarray(predictor.pixel_rays(cam), np.float64)  # [H, W, 3]
  world = rays @ np.asarray(cam.viewmat, np.float64)[:3, :3]  # R^T d, row-wise
  unseen = np.ones(rays.shape[:2], bool)
  for c in seen_cams:
    d = world @ np.asarray(c.viewmat, np.float64)[:3, :3].T
    z = d[..., 2]
    zs = np.where(z > 1e-9, z, 1.0)
    x = float(c.fx) * d[..., 0] / zs + float(c.cx)
    y = float(c.fy) * d[..., 1] / zs + float(c.cy)
    unseen &= ~((z > 1e-9) & (x >= 0) & (x <= c.width) & (y >= 0) & (y <= c.height))
  return unseen
