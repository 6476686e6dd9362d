"""The run's camera path as outputs: the path video and the cameras as `transforms.json`.

  The path is I0's camera, then every pose of the schedule in visiting order (the order
  the loop inpainted them, e.g. 0, +10, -10, +20, ... for `outward10`): the cameras of
  `cameras.json`. Matrices are float64 [4, 4] camera-to-world (`c2w`: columns the
  camera's x, y, z axes in OpenCV convention, x right, y down, z forward, then its centre
  in metres); the world is the run's (I0's camera frame for a photograph).

  Interpolation between consecutive cameras a, b at t in [0, 1): rotation by spherical
  linear interpolation of unit quaternions (the shorter arc; a normalised lerp when the
  two are within `_SLERP_LINEAR_DOT` of each other), centre by linear interpolation.
  `frames_per_segment` N frames per segment (t = j / N, j = 0..N-1), then the last
  camera: N (P - 1) + 1 frames for P cameras. At t = 0 the frame is camera a's own
  matrix (not a quaternion round trip), so the video passes through the run's poses
  exactly: its frame N k is the render `views/` and the loop used at pose k.

  `write_path_video` renders the final scene along that path (H.264 `path.mp4`, or
  `path.gif` as the turntable falls back); `write_transforms` writes the cameras of
  `cameras.json` as a Nerfstudio `transforms.json` (OpenGL axes, per-frame intrinsics,
  each frame's completed image as `file_path`; `fd_jax.data.trajectory`).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from fd_jax.data import writers
from fd_jax.data import trajectory
from fd_jax.errors import UserError
from fd_jax.splatting import camera as camera_lib

__all__ = ["check_config", "rotmat_to_quat", "quat_to_rotmat", "slerp", "interpolate_c2w",
           "interpolate_path", "path_c2w", "path_cameras", "write_path_video",
           "transforms_records", "write_transforms", "VIDEO_NAME", "TRANSFORMS_NAME"]

VIDEO_NAME = "path"  # path.mp4 (or path.gif)
TRANSFORMS_NAME = "transforms.json"
# Quaternions closer than this (|cos of half the angle|) are interpolated linearly and
# renormalised: slerp's sin(angle) denominator loses precision there (< 0.0002 degrees).
_SLERP_LINEAR_DOT = 1.0 - 1e-12


def check_config(output_cfg) -> None:
  """UserError for a bad `output.path_video` or `path_video_frames_per_segment` (before
  any work)."""
  if output_cfg.path_video not in ("auto", "on", "off"):
    raise UserError(f"output.path_video {output_cfg.path_video!r} is unknown; use auto (a "
                    "video for a camera path, not for the yaw schedule), on or off")
  n = output_cfg.path_video_frames_per_segment
  if isinstance(n, bool) or not isinstance(n, int) or n < 1:
    raise UserError(f"output.path_video_frames_per_segment must be a whole number >= 1, got "
                    f"{n!r}; e.g. --config.output.path_video_frames_per_segment=8")


def rotmat_to_quat(r) -> np.ndarray:
  """Unit quaternion wxyz [4] (w >= 0) of a rotation matrix [3, 3] (Shepperd's method:
  the largest of the four squared components is computed first, for stability)."""
  r = np.asarray(r, np.float64)
  tr = np.trace(r)
  diag = np.array([tr, r[0, 0], r[1, 1], r[2, 2]])
  k = int(np.argmax(diag))
  if k == 0:
    s = 2.0 * np.sqrt(1.0 + tr)
    q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
  elif k == 1:
    s = 2.0 * np.sqrt(max(1.0 + r[0, 0] - r[1, 1] - r[2, 2], 0.0))
    q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
  elif k == 2:
    s = 2.0 * np.sqrt(max(1.0 + r[1, 1] - r[0, 0] - r[2, 2], 0.0))
    q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
  else:
    s = 2.0 * np.sqrt(max(1.0 + r[2, 2] - r[0, 0] - r[1, 1], 0.0))
    q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
  q = np.asarray(q) / np.linalg.norm(q)
  return -q if q[0] < 0 else q


def quat_to_rotmat(q) -> np.ndarray:
  """Rotation matrix [3, 3] float64 of a quaternion wxyz [4] (normalised first)."""
  w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
  return np.array([
      [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def slerp(q0, q1, t: float) -> np.ndarray:
  """Unit quaternion wxyz [4] a fraction `t` of the way from q0 to q1 along the shorter
  great arc (q and -q are one rotation)."""
  q0 = np.asarray(q0, np.float64) / np.linalg.norm(q0)
  q1 = np.asarray(q1, np.float64) / np.linalg.norm(q1)
  dot = float(q0 @ q1)
  if dot < 0.0:
    q1, dot = -q1, -dot
  if dot > _SLERP_LINEAR_DOT:
    q = (1.0 - t) * q0 + t * q1
  else:
    angle = np.arccos(min(dot, 1.0))
    q = (np.sin((1.0 - t) * angle) * q0 + np.sin(t * angle) * q1) / np.sin(angle)
  return q / np.linalg.norm(q)


def interpolate_c2w(a, b, t: float) -> np.ndarray:
  """The rigid camera-to-world [4, 4] a fraction `t` from `a` to `b` (slerp, lerp);
  `a` itself at t = 0, `b` itself at t = 1."""
  a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
  if t == 0.0:
    return a.copy()
  if t == 1.0:
    return b.copy()
  out = np.eye(4)
  out[:3, :3] = quat_to_rotmat(slerp(rotmat_to_quat(a[:3, :3]), rotmat_to_quat(b[:3, :3]), t))
  out[:3, 3] = (1.0 - t) * a[:3, 3] + t * b[:3, 3]
  return out


def interpolate_path(c2ws, frames_per_segment: int) -> list[np.ndarray]:
  """N (P - 1) + 1 camera-to-world matrices along P cameras (see the module docstring)."""
  c2ws = [np.asarray(m, np.float64) for m in c2ws]
  n = int(frames_per_segment)
  if n < 1:
    raise ValueError(f"frames_per_segment must be >= 1, got {frames_per_segment!r}")
  if not c2ws:
    raise ValueError("no cameras to interpolate")
  out = []
  for a, b in zip(c2ws[:-1], c2ws[1:]):
    out += [interpolate_c2w(a, b, j / n) for j in range(n)]
  return out + [c2ws[-1].copy()]


def _rigid_inverse(m) -> np.ndarray:
  """The inverse of a rigid [4, 4] (world-to-camera <-> camera-to-world), float64."""
  v = np.asarray(m, np.float64)
  out = np.eye(4)
  out[:3, :3] = v[:3, :3].T
  out[:3, 3] = -v[:3, :3].T @ v[:3, 3]
  return out


def path_cameras(cam0: camera_lib.Camera, poses) -> list[camera_lib.Camera]:
  """I0's camera, then the camera of every pose (`schedule.Pose`) in visiting order."""
  return [cam0] + [p.camera(cam0) for p in poses]


def path_c2w(cameras) -> list[np.ndarray]:
  """The camera-to-world matrices (float64 [4, 4]) of fd_jax cameras."""
  return [_rigid_inverse(c.viewmat) for c in cameras]


def _video_cameras(cameras, frames_per_segment: int) -> list[camera_lib.Camera]:
  """The cameras of the video's frames: the path's own at every N-th frame (bit for bit),
  the interpolated ones between (float32 viewmats, the path's intrinsics)."""
  n = int(frames_per_segment)
  c2ws = interpolate_path(path_c2w(cameras), n)
  out = []
  for i, m in enumerate(c2ws):
    if i % n == 0:
      out.append(cameras[i // n])
    else:
      out.append(dataclasses.replace(cameras[0], viewmat=jnp.asarray(
          _rigid_inverse(m), jnp.float32)))
  return out


def wanted(output_cfg, poses) -> bool:
  """`output.path_video`: on, off, or auto = on when a visited pose is not a published yaw
  pose (a camera path, whose moves the turntable's yaw sweep does not show)."""
  if output_cfg.path_video == "auto":
    return any(p.yaw_deg is None or p.backward_m for p in poses)
  return output_cfg.path_video == "on"


def write_path_video(stage, config, poses, renderer, scene, cam0, log) -> str | None:
  """Renders `scene` along I0 then `poses` (visiting order) to `path.mp4` (`path.gif`
  when `output.turntable_format` is gif or no H.264 encoder is installed, said in the
  log); returns the file name, or None when not `wanted` or without poses."""
  if not poses or not wanted(config.output, poses):
    return None
  cameras = _video_cameras(path_cameras(cam0, poses),
                           int(config.output.path_video_frames_per_segment))
  frames = [renderer(scene, c).rgb for c in cameras]
  fmt = config.output.turntable_format
  if fmt == "mp4":
    try:
      writers.save_mp4(stage.file(f"{VIDEO_NAME}.mp4"), frames)
      return f"{VIDEO_NAME}.mp4"
    except RuntimeError as e:
      log(f"note: {e}; writing {VIDEO_NAME}.gif instead")
  writers.save_gif(stage.file(f"{VIDEO_NAME}.gif"), frames)
  return f"{VIDEO_NAME}.gif"


def transforms_records(cameras: dict) -> tuple[list, list]:
  """(CameraRecords, file paths) of a run's cameras record (`cameras.json`'s dict):
  every frame's camera-to-world and the run's intrinsics; the file of each frame is
  the image the scene was fitted to (I0's `image`, a step's `inpainted`), or ''."""
  k = np.asarray(cameras["K"], np.float64)
  width, height = int(cameras["width"]), int(cameras["height"])
  records, files = [], []
  for frame in cameras["frames"]:
    records.append(trajectory.CameraRecord(
        _rigid_inverse(frame["viewmat"]), float(k[0, 0]), float(k[1, 1]), float(k[0, 2]),
        float(k[1, 2]), width, height))
    files.append(frame.get("inpainted") or frame.get("image") or "")
  return records, files


def write_transforms(path: str, cameras: dict) -> None:
  """The run's cameras (`cameras.json`'s dict) as a Nerfstudio `transforms.json` at
  `path` (in the workdir: its `file_path`s are relative to it), written atomically."""
  records, files = transforms_records(cameras)
  trajectory.write_transforms(path, records, file_paths=files)
