"""Slow, all-pairs numpy float64 reference renderer for 3D Gaussian splatting.

This module is a deliberately simple, obviously-correct re-implementation of
the original 3DGS / gsplat forward pass. It has no tiles: every visible
Gaussian is tested against every pixel. It is used by tests to check the fast
tiled JAX rasterizer and must not share code with it.

Conventions:
  * Camera axes follow OpenCV (x right, y down, z forward).
  * `viewmat` is the 4x4 world-to-camera matrix [R t; 0 1].
  * Quaternions are (w, x, y, z) and are normalised here.
  * Pixel (u, v) (column u, row v) has centre (u + 0.5, v + 0.5).
"""

import numpy as np

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (
    1.0925484305920792,
    -1.0925484305920792,
    0.31539156525252005,
    -1.0925484305920792,
    0.5462742152960396,
)
SH_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)

# Per-axis box half extent, in standard deviations.
BOX_SIGMAS = 3.33
MAX_ALPHA = 0.99
MIN_ALPHA = 1.0 / 255.0
MIN_TRANSMITTANCE = 1e-4


def eval_sh(degree, sh, dirs):
  """Evaluates real spherical harmonics with the 3DGS sign convention.

  Args:
    degree: SH degree in [0, 3].
    sh: [N, K, 3] coefficients with K >= (degree + 1)^2.
    dirs: [N, 3] unit view directions.

  Returns:
    [N, 3] SH value (WITHOUT the +0.5 offset and without clamping).
  """
  if not 0 <= degree <= 3:
    raise ValueError(f"Unsupported SH degree {degree}.")
  sh = np.asarray(sh, dtype=np.float64)
  dirs = np.asarray(dirs, dtype=np.float64)
  if sh.shape[1] < (degree + 1) ** 2:
    raise ValueError(
        f"Need {(degree + 1) ** 2} SH coefficients, got {sh.shape[1]}.")
  result = SH_C0 * sh[:, 0]
  if degree < 1:
    return result
  x = dirs[:, 0:1]
  y = dirs[:, 1:2]
  z = dirs[:, 2:3]
  result = (result - SH_C1 * y * sh[:, 1] + SH_C1 * z * sh[:, 2] -
            SH_C1 * x * sh[:, 3])
  if degree < 2:
    return result
  xx, yy, zz = x * x, y * y, z * z
  xy, yz, xz = x * y, y * z, x * z
  result = (result + SH_C2[0] * xy * sh[:, 4] + SH_C2[1] * yz * sh[:, 5] +
            SH_C2[2] * (2.0 * zz - xx - yy) * sh[:, 6] +
            SH_C2[3] * xz * sh[:, 7] + SH_C2[4] * (xx - yy) * sh[:, 8])
  if degree < 3:
    return result
  result = (result + SH_C3[0] * y * (3.0 * xx - yy) * sh[:, 9] +
            SH_C3[1] * xy * z * sh[:, 10] +
            SH_C3[2] * y * (4.0 * zz - xx - yy) * sh[:, 11] +
            SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh[:, 12] +
            SH_C3[4] * x * (4.0 * zz - xx - yy) * sh[:, 13] +
            SH_C3[5] * z * (xx - yy) * sh[:, 14] +
            SH_C3[6] * x * (xx - 3.0 * yy) * sh[:, 15])
  return result


def quat_to_rotmat(quats):
  """Converts (w, x, y, z) quaternions to rotation matrices.

  Args:
    quats: [N, 4] quaternions, not necessarily unit; they are normalised.

  Returns:
    [N, 3, 3] rotation matrices.
  """
  q = np.asarray(quats, dtype=np.float64)
  q = q / np.linalg.norm(q, axis=-1, keepdims=True)
  w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
  rot = np.empty((q.shape[0], 3, 3), dtype=np.float64)
  rot[:, 0, 0] = 1.0 - 2.0 * (y * y + z * z)
  rot[:, 0, 1] = 2.0 * (x * y - w * z)
  rot[:, 0, 2] = 2.0 * (x * z + w * y)
  rot[:, 1, 0] = 2.0 * (x * y + w * z)
  rot[:, 1, 1] = 1.0 - 2.0 * (x * x + z * z)
  rot[:, 1, 2] = 2.0 * (y * z - w * x)
  rot[:, 2, 0] = 2.0 * (x * z - w * y)
  rot[:, 2, 1] = 2.0 * (y * z + w * x)
  rot[:, 2, 2] = 1.0 - 2.0 * (x * x + y * y)
  return rot


def covariance_3d(quats, scales):
  """Builds world-space covariances Sigma = Rq diag(s)^2 Rq^T.

  Args:
    quats: [N, 4] (w, x, y, z) quaternions (normalised internally).
    scales: [N, 3] positive standard deviations.

  Returns:
    [N, 3, 3] covariance matrices.
  """
  rot = quat_to_rotmat(quats)
  m = rot * np.asarray(scales, dtype=np.float64)[:, None, :]  # Rq diag(s).
  return m @ np.swapaxes(m, -1, -2)


def camera_centre(viewmat):
  """Returns the camera centre -R^T t in world coordinates.

  Args:
    viewmat: [4, 4] world-to-camera matrix.

  Returns:
    [3] camera centre.
  """
  viewmat = np.asarray(viewmat, dtype=np.float64)
  rot = viewmat[:3, :3]
  trans = viewmat[:3, 3]
  return -rot.T @ trans


def project_gaussians(means, quats, scales, viewmat, K, width, height,
                      near=0.01, far=1e10, eps2d=0.3):
  """Projects 3D Gaussians to 2D screen-space Gaussians (EWA splatting).

  Args:
    means: [N, 3] world-space centres.
    quats: [N, 4] (w, x, y, z) rotations, not necessarily unit.
    scales: [N, 3] positive standard deviations.
    viewmat: [4, 4] world-to-camera matrix [R t; 0 1].
    K: [3, 3] intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].
    width: image width in pixels.
    height: image height in pixels.
    near: near plane; Gaussians with z < near are culled.
    far: far plane; Gaussians with z > far are culled.
    eps2d: value added to the diagonal of the 2D covariance.

  Returns:
    dict with
      mean2d: [N, 2] pixel-space centres (x, y).
      conic: [N, 3] (a, b, c) of the inverse 2D covariance [[a, b], [b, c]].
      depth: [N] camera-space z.
      cov2d: [N, 2, 2] 2D covariances (eps2d included).
      visible: [N] bool mask; False means the Gaussian contributes nothing.
    Entries for culled Gaussians are finite but meaningless.
  """
  means = np.asarray(means, dtype=np.float64)
  viewmat = np.asarray(viewmat, dtype=np.float64)
  K = np.asarray(K, dtype=np.float64)
  n = means.shape[0]
  rot = viewmat[:3, :3]
  trans = viewmat[:3, 3]
  fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]

  p_cam = means @ rot.T + trans
  x, y, z = p_cam[:, 0], p_cam[:, 1], p_cam[:, 2]
  depth_ok = (z >= near) & (z <= far)
  # Avoid division by zero for culled Gaussians; their outputs are unused.
  zs = np.where(depth_ok, z, 1.0)

  mean2d = np.stack([fx * x / zs + cx, fy * y / zs + cy], axis=-1)

  cov_world = covariance_3d(quats, scales)
  cov_cam = rot[None] @ cov_world @ rot.T[None]

  tan_fovx = 0.5 * width / fx
  tan_fovy = 0.5 * height / fy
  lim_x_pos = (width - cx) / fx + 0.3 * tan_fovx
  lim_x_neg = cx / fx + 0.3 * tan_fovx
  lim_y_pos = (height - cy) / fy + 0.3 * tan_fovy
  lim_y_neg = cy / fy + 0.3 * tan_fovy
  tx = zs * np.clip(x / zs, -lim_x_neg, lim_x_pos)
  ty = zs * np.clip(y / zs, -lim_y_neg, lim_y_pos)

  jac = np.zeros((n, 2, 3), dtype=np.float64)
  jac[:, 0, 0] = fx / zs
  jac[:, 0, 2] = -fx * tx / (zs * zs)
  jac[:, 1, 1] = fy / zs
  jac[:, 1, 2] = -fy * ty / (zs * zs)
  cov2d = jac @ cov_cam @ np.swapaxes(jac, -1, -2)
  cov2d = cov2d + eps2d * np.eye(2)[None]

  det = cov2d[:, 0, 0] * cov2d[:, 1, 1] - cov2d[:, 0, 1] * cov2d[:, 1, 0]
  det_ok = det > 0.0
  safe_det = np.where(det_ok, det, 1.0)
  conic = np.stack([
      cov2d[:, 1, 1] / safe_det,
      -cov2d[:, 0, 1] / safe_det,
      cov2d[:, 0, 0] / safe_det,
  ], axis=-1)

  ext_x = BOX_SIGMAS * np.sqrt(np.maximum(cov2d[:, 0, 0], 0.0))
  ext_y = BOX_SIGMAS * np.sqrt(np.maximum(cov2d[:, 1, 1], 0.0))
  off_screen = ((mean2d[:, 0] + ext_x <= 0.0) |
                (mean2d[:, 0] - ext_x >= width) |
                (mean2d[:, 1] + ext_y <= 0.0) |
                (mean2d[:, 1] - ext_y >= height))

  visible = depth_ok & det_ok & ~off_screen
  return dict(mean2d=mean2d, conic=conic, depth=z, cov2d=cov2d,
              visible=visible)


def compute_colors(colors, means, viewmat, sh_degree):
  """Resolves per-Gaussian RGB colours.

  Args:
    colors: [N, 3] colours if sh_degree is None, else [N, K, 3] SH
      coefficients with K >= (sh_degree + 1)^2.
    means: [N, 3] world-space centres.
    viewmat: [4, 4] world-to-camera matrix.
    sh_degree: None or SH degree in [0, 3].

  Returns:
    [N, 3] colours; for SH, max(SH(dir) + 0.5, 0).
  """
  colors = np.asarray(colors, dtype=np.float64)
  if sh_degree is None:
    return colors
  means = np.asarray(means, dtype=np.float64)
  dirs = means - camera_centre(viewmat)[None]
  dirs = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
  return np.maximum(eval_sh(sh_degree, colors, dirs) + 0.5, 0.0)


def reference_rasterize(means, quats, scales, opacities, colors, viewmat, K,
                        *, width, height, sh_degree=None, background=None,
                        near=0.01, far=1e10, eps2d=0.3):
  """Renders Gaussians by brute force over all (Gaussian, pixel) pairs.

  Args:
    means: [N, 3] world-space centres.
    quats: [N, 4] (w, x, y, z) rotations, not necessarily unit.
    scales: [N, 3] positive standard deviations.
    opacities: [N] opacities in [0, 1].
    colors: [N, 3] colours if sh_degree is None, else [N, (d+1)^2, 3] SH
      coefficients.
    viewmat: [4, 4] world-to-camera matrix [R t; 0 1].
    K: [3, 3] intrinsics.
    width: image width W.
    height: image height H.
    sh_degree: None or SH degree d in [0, 3].
    background: optional [3] background colour (default zeros).
    near: near plane.
    far: far plane.
    eps2d: 2D covariance dilation.

  Returns:
    dict of float64 arrays:
      rgb: [H, W, 3] colour, background blended by final transmittance.
      depth: [H, W] expected depth (accumulated z / alpha; 0 where
        alpha < 1e-10).
      alpha: [H, W] accumulated opacity 1 - T_final.
  """
  opacities = np.asarray(opacities, dtype=np.float64).reshape(-1)
  if background is None:
    background = np.zeros(3, dtype=np.float64)
  background = np.asarray(background, dtype=np.float64).reshape(3)

  proj = project_gaussians(means, quats, scales, viewmat, K, width, height,
                           near=near, far=far, eps2d=eps2d)
  rgb_g = compute_colors(colors, means, viewmat, sh_degree)

  # Pixel centres, flattened row-major: index = v * W + u.
  us, vs = np.meshgrid(np.arange(width, dtype=np.float64) + 0.5,
                       np.arange(height, dtype=np.float64) + 0.5,
                       indexing="xy")
  px = us.reshape(-1)
  py = vs.reshape(-1)
  num_pix = px.shape[0]

  trans_t = np.ones(num_pix, dtype=np.float64)
  rgb_acc = np.zeros((num_pix, 3), dtype=np.float64)
  depth_acc = np.zeros(num_pix, dtype=np.float64)
  done = np.zeros(num_pix, dtype=bool)

  depth = proj["depth"]
  order = np.argsort(depth, kind="stable")
  for i in order:
    if not proj["visible"][i]:
      continue
    a, b, c = proj["conic"][i]
    dx = px - proj["mean2d"][i, 0]
    dy = py - proj["mean2d"][i, 1]
    power = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
    alpha = np.minimum(MAX_ALPHA, opacities[i] * np.exp(-power))
    active = (~done) & (power >= 0.0) & (alpha >= MIN_ALPHA)
    next_t = trans_t * (1.0 - alpha)
    stop = active & ~(next_t > MIN_TRANSMITTANCE)
    done |= stop
    add = active & ~stop
    w = np.where(add, alpha * trans_t, 0.0)
    rgb_acc += w[:, None] * rgb_g[i][None]
    depth_acc += w * depth[i]
    trans_t = np.where(add, next_t, trans_t)

  acc_alpha = 1.0 - trans_t
  rgb_out = rgb_acc + trans_t[:, None] * background[None]
  depth_out = np.where(acc_alpha >= 1e-10,
                       depth_acc / np.where(acc_alpha >= 1e-10, acc_alpha, 1.0),
                       0.0)
  return dict(
      rgb=rgb_out.reshape(height, width, 3),
      depth=depth_out.reshape(height, width),
      alpha=acc_alpha.reshape(height, width),
  )


if __name__ == "__main__":
  _w, _h = 32, 24
  _k = np.array([[40.0, 0.0, _w / 2], [0.0, 40.0, _h / 2], [0.0, 0.0, 1.0]])
  _out = reference_rasterize(
      means=np.array([[0.0, 0.0, 3.0]]),
      quats=np.array([[2.0, 0.0, 0.0, 0.0]]),  # Non-unit on purpose.
      scales=np.array([[1.0, 1.0, 0.1]]),
      opacities=np.array([1.0]),
      colors=np.array([[0.2, 0.6, 0.9]]),
      viewmat=np.eye(4),
      K=_k,
      width=_w,
      height=_h,
  )
  _v, _u = _h // 2, _w // 2
  print("centre rgb  :", _out["rgb"][_v, _u])
  print("centre alpha:", _out["alpha"][_v, _u])
  print("centre depth:", _out["depth"][_v, _u])
