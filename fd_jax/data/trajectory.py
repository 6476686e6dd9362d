"""Camera trajectories in the Nerfstudio formats: `transforms.json` and `camera_path.json`.

  Both files hold CAMERA-TO-WORLD matrices in OpenGL / Blender camera axes (x right, y up,
  z backward, the camera looking along -z). fd_jax uses OpenCV camera axes (x right, y
  down, z forward), so reading negates the second and third columns of the rotation
  (`c2w[:3, 1:3] *= -1`) and writing does the same back; the world frame is the file's
  own and is not changed (for the cameras of an fd_jax run it is I0's camera frame,
  OpenCV axes, as in `fd_jax.completion.paths`). The world-to-camera viewmat of a record
  is the inverse of its `c2w`. The sign flip is exact, so write -> read returns the same
  float64 matrices and intrinsics.

  `transforms.json` (NeRF / Nerfstudio datasets): `frames[]` with `transform_matrix`
  (4x4 nested lists, or 3x4), intrinsics `fl_x fl_y cx cy w h` at the top level or per
  frame (a frame's own win), or `camera_angle_x` (horizontal field of view in radians;
  then the width and height come from `w h` or from the frame's image file). `fl_y`
  defaults to `fl_x`, `cx cy` to the image centre. Distortion coefficients are ignored
  (pinhole cameras only).
  `camera_path.json` (what the Nerfstudio viewer exports and loads, what `ns-render`
  replays):
  `camera_path[]` with `camera_to_world` (a flattened row-major 4x4, or nested) and `fov`
  (VERTICAL field of view in degrees), plus top-level `render_width`, `render_height`;
  fx = fy = render_height / (2 tan(fov / 2)) and the principal point at the image centre,
  as `ns-render` does. Only `camera_type` "perspective" is supported.

  `relative_to(cameras, reference)` re-expresses cameras in the frame of one of them
  (e.g. a dataset's first frame as I0).

  A `CameraRecord` holds c2w float64 [4, 4] (OpenCV axes, camera-to-world, metres) and
  the pinhole intrinsics in pixels (fx, fy, cx, cy; pixel centres at +0.5) of a
  width x height image. Refused with a one-line UserError naming the file and the frame:
  missing keys, non-finite values, non-rigid matrices (rotation not orthonormal within
  `RIGID_TOL` or a reflection), bad intrinsics, an empty path.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os

import numpy as np
from PIL import Image

from fd_jax.data import writers
from fd_jax.errors import UserError
from fd_jax.splatting import camera as camera_lib

__all__ = ["CameraRecord", "read_trajectory", "read_transforms", "read_camera_path",
           "write_transforms", "write_camera_path", "relative_to", "opengl_to_opencv",
           "opencv_to_opengl", "RIGID_TOL"]

RIGID_TOL = 1e-4  # Largest |R^T R - I| entry of a rotation read from a file.
_IMAGE_SUFFIXES = ("", ".png", ".jpg", ".jpeg")  # Blender's file_path omits the suffix.


@dataclasses.dataclass(frozen=True)
class CameraRecord:
  """One camera: `c2w` float64 [4, 4] camera-to-world in OpenCV axes; intrinsics in px."""
  c2w: np.ndarray
  fx: float
  fy: float
  cx: float
  cy: float
  width: int
  height: int

  @property
  def viewmat(self) -> np.ndarray:
    """float64 [4, 4] world-to-camera (the inverse of the rigid `c2w`)."""
    r, t = self.c2w[:3, :3], self.c2w[:3, 3]
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r.T, -r.T @ t
    return out

  def camera(self) -> camera_lib.Camera:
    """The fd_jax camera (float32, world-to-camera viewmat)."""
    return camera_lib.make_camera(fx=self.fx, fy=self.fy, cx=self.cx, cy=self.cy,
                                  width=self.width, height=self.height,
                                  viewmat=self.viewmat)


def opengl_to_opencv(c2w) -> np.ndarray:
  """float64 copy of a camera-to-world matrix with its camera's y and z axes negated
  (OpenGL <-> OpenCV; the same operation both ways)."""
  out = np.array(c2w, np.float64)
  out[:3, 1:3] *= -1
  return out


opencv_to_opengl = opengl_to_opencv


def _fail(where: str, problem: str) -> UserError:
  return UserError(f"{where}: {problem}")


def _matrix(value, where: str, key: str) -> np.ndarray:
  """The 4x4 float64 of a nested or flattened (row-major) 4x4 or 3x4 list, checked rigid."""
  try:
    m = np.array(value, np.float64)
  except (TypeError, ValueError):
    raise _fail(where, f"{key} is not a matrix of numbers") from None
  if m.size in (12, 16) and m.shape in ((12,), (16,), (3, 4), (4, 4)):
    m = m.reshape(-1, 4)
  else:
    raise _fail(where, f"{key} has shape {m.shape}; expected a 4x4 (or 3x4) matrix, nested "
                "or flattened row by row")
  if m.shape == (3, 4):
    m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
  if not np.all(np.isfinite(m)):
    raise _fail(where, f"{key} has NaN or infinite entries; give finite numbers")
  if np.max(np.abs(m[3] - [0.0, 0.0, 0.0, 1.0])) > RIGID_TOL:
    raise _fail(where, f"{key} has last row {m[3].tolist()}, not [0, 0, 0, 1]; give a rigid "
                "camera-to-world transform")
  r = m[:3, :3]
  off = float(np.max(np.abs(r.T @ r - np.eye(3))))
  if off > RIGID_TOL:
    raise _fail(where, f"{key} is not rigid: its rotation is off orthonormal by {off:.3g} "
                f"(more than {RIGID_TOL:g}; scaled or sheared?); give a rotation and a "
                "translation only")
  if np.linalg.det(r) < 0:
    raise _fail(where, f"{key} is a reflection (determinant {np.linalg.det(r):.3g}); give a "
                "right-handed rotation")
  return m


def _number(container: dict, key: str, where: str) -> float:
  value = container[key]
  if isinstance(value, bool) or not isinstance(value, (int, float)):
    raise _fail(where, f"{key} = {value!r} is not a number")
  if not math.isfinite(value):
    raise _fail(where, f"{key} = {value!r} is not finite")
  return float(value)


def _size(container: dict, key: str, where: str) -> int:
  value = _number(container, key, where)
  if not value.is_integer() or value < 1:
    raise _fail(where, f"{key} = {container[key]!r} must be a whole number of pixels >= 1")
  return int(value)


def _record(c2w_gl, fx, fy, cx, cy, width, height, where: str) -> CameraRecord:
  if not (fx > 0 and fy > 0):
    raise _fail(where, f"focal lengths fx={fx:g}, fy={fy:g} must be positive")
  return CameraRecord(opengl_to_opencv(c2w_gl), float(fx), float(fy), float(cx), float(cy),
                      int(width), int(height))


def _load_json(path: str, what: str):
  if not os.path.isfile(path):
    raise UserError(f"{what} not found: {path!r}")
  try:
    with open(path, encoding="utf-8") as f:
      return json.load(f)
  except (OSError, UnicodeDecodeError, ValueError) as e:
    raise UserError(f"cannot read {what} {path}: {e}") from None


def _image_size(root: str, file_path, where: str):
  """(w, h) of the frame's image file, trying Blender's suffix-less names."""
  if isinstance(file_path, str) and file_path:
    for suffix in _IMAGE_SUFFIXES:
      candidate = os.path.join(root, file_path + suffix)
      if os.path.isfile(candidate):
        try:
          with Image.open(candidate) as im:
            return im.size
        except OSError:
          break
  raise _fail(where, f"no w and h, and no readable image at file_path {file_path!r} to take "
              "them from; add \"w\" and \"h\" (pixels) to the file")


def read_transforms(path: str) -> list[CameraRecord]:
  """The cameras of a NeRF / Nerfstudio `transforms.json` (see the module docstring)."""
  meta = _load_json(path, "transforms file")
  if not isinstance(meta, dict) or "frames" not in meta:
    raise UserError(f"{path}: no \"frames\" list; not a transforms.json")
  return _transforms(meta, path)


def _transforms(meta: dict, path: str) -> list[CameraRecord]:
  frames = meta["frames"]
  if not isinstance(frames, list) or not frames:
    raise UserError(f"{path}: \"frames\" is empty; give at least one camera")
  root = os.path.dirname(os.path.abspath(path))
  out = []
  for i, frame in enumerate(frames):
    where = f"{path} frame {i}"
    if not isinstance(frame, dict):
      raise _fail(where, "is not an object with a transform_matrix")
    both = {**meta, **frame}  # a frame's own intrinsics win
    if "transform_matrix" not in frame:
      raise _fail(where, "has no transform_matrix")
    c2w = _matrix(frame["transform_matrix"], where, "transform_matrix")
    if "w" in both and "h" in both:
      width, height = _size(both, "w", where), _size(both, "h", where)
    else:
      width, height = _image_size(root, frame.get("file_path"), where)
    if "fl_x" in both:
      fx = _number(both, "fl_x", where)
    elif "camera_angle_x" in both:
      angle = _number(both, "camera_angle_x", where)
      if not 0 < angle < math.pi:
        raise _fail(where, f"camera_angle_x = {angle:g} must be in (0, pi) radians")
      fx = 0.5 * width / math.tan(0.5 * angle)
    else:
      raise _fail(where, "has no intrinsics: give fl_x (and fl_y, cx, cy, w, h) or "
                  "camera_angle_x, in the frame or at the top level")
    fy = _number(both, "fl_y", where) if "fl_y" in both else fx
    cx = _number(both, "cx", where) if "cx" in both else width / 2.0
    cy = _number(both, "cy", where) if "cy" in both else height / 2.0
    out.append(_record(c2w, fx, fy, cx, cy, width, height, where))
  return out


def read_camera_path(path: str) -> list[CameraRecord]:
  """The cameras of a Nerfstudio viewer `camera_path.json` (see the module docstring)."""
  meta = _load_json(path, "camera path file")
  if not isinstance(meta, dict) or "camera_path" not in meta:
    raise UserError(f"{path}: no \"camera_path\" list; not a Nerfstudio camera_path.json")
  return _camera_path(meta, path)


def _camera_path(meta: dict, path: str) -> list[CameraRecord]:
  kind = meta.get("camera_type", "perspective")
  if kind != "perspective":
    raise UserError(f"{path}: camera_type {kind!r} is not supported; only perspective cameras")
  for key in ("render_width", "render_height"):
    if key not in meta:
      raise UserError(f"{path}: no {key}; give the image size in pixels")
  width, height = _size(meta, "render_width", path), _size(meta, "render_height", path)
  cameras = meta["camera_path"]
  if not isinstance(cameras, list) or not cameras:
    raise UserError(f"{path}: \"camera_path\" is empty; give at least one camera")
  out = []
  for i, cam in enumerate(cameras):
    where = f"{path} camera_path[{i}]"
    if not isinstance(cam, dict):
      raise _fail(where, "is not an object with camera_to_world and fov")
    for key in ("camera_to_world", "fov"):
      if key not in cam:
        raise _fail(where, f"has no {key}")
    c2w = _matrix(cam["camera_to_world"], where, "camera_to_world")
    fov = _number(cam, "fov", where)
    if not 0 < fov < 180:
      raise _fail(where, f"fov = {fov:g} must be in (0, 180) degrees (vertical)")
    f = 0.5 * height / math.tan(math.radians(fov) / 2)
    out.append(_record(c2w, f, f, width / 2.0, height / 2.0, width, height, where))
  return out


def read_trajectory(path: str) -> list[CameraRecord]:
  """The cameras of either file: a `camera_path` list (camera_path.json) or `frames`."""
  meta = _load_json(path, "trajectory file")
  if isinstance(meta, dict) and "camera_path" in meta:
    return _camera_path(meta, path)
  if isinstance(meta, dict) and "frames" in meta:
    return _transforms(meta, path)
  raise UserError(f"{path}: neither a Nerfstudio camera_path.json (\"camera_path\") nor a "
                  "transforms.json (\"frames\")")


def write_transforms(path: str, cameras, *, file_paths=None) -> None:
  """Writes `cameras` (CameraRecords, OpenCV axes) as a Nerfstudio `transforms.json`.

  Matrices in OpenGL axes, intrinsics per frame (`fl_x fl_y cx cy w h`), and each
  frame's `file_path` when given (Nerfstudio's dataset loader needs them; a viewer
  replaying the path does not). Written atomically.
  """
  cameras = list(cameras)
  if not cameras:
    raise ValueError("no cameras to write")
  if file_paths is not None and len(file_paths) != len(cameras):
    raise ValueError(f"{len(file_paths)} file paths for {len(cameras)} cameras")
  frames = []
  for i, cam in enumerate(cameras):
    frame = {} if file_paths is None else {"file_path": str(file_paths[i])}
    frame.update(transform_matrix=opencv_to_opengl(cam.c2w).tolist(), fl_x=float(cam.fx),
                 fl_y=float(cam.fy), cx=float(cam.cx), cy=float(cam.cy), w=int(cam.width),
                 h=int(cam.height))
    frames.append(frame)
  writers.save_json(path, {"camera_model": "OPENCV", "frames": frames})


def write_camera_path(path: str, cameras, *, fps: float) -> None:
  """Writes `cameras` (CameraRecords, OpenCV axes, one image size) as a Nerfstudio
  viewer `camera_path.json`: every camera is both a keyframe (what the viewer's "load
  path" reads) and a frame of `camera_path` (what `ns-render` replays), at `fps`.

  The format holds a vertical field of view only: fy is kept (fov from it), fx and the
  principal point are not (read back, fx = fy and the principal point is the centre).
  Written atomically.
  """
  cameras = list(cameras)
  if not cameras:
    raise ValueError("no cameras to write")
  sizes = {(int(c.width), int(c.height)) for c in cameras}
  if len(sizes) != 1:
    raise ValueError(f"camera_path.json holds one image size; got {sorted(sizes)}")
  ((width, height),) = sizes
  frames = []
  for cam in cameras:
    frames.append({"camera_to_world": opencv_to_opengl(cam.c2w).flatten().tolist(),
                   "fov": math.degrees(2 * math.atan(0.5 * height / float(cam.fy))),
                   "aspect": width / height})
  keyframes = [{"matrix": f["camera_to_world"], "fov": f["fov"], "aspect": f["aspect"],
                "override_transition_enabled": False, "override_transition_sec": None}
               for f in frames]
  writers.save_json(path, {
      "default_fov": frames[0]["fov"], "default_transition_sec": 1.0 / float(fps),
      "keyframes": keyframes, "camera_type": "perspective", "render_height": height,
      "render_width": width, "fps": float(fps), "seconds": len(frames) / float(fps),
      "is_cycle": False, "smoothness_value": 0.0, "camera_path": frames})


def relative_to(cameras, reference: CameraRecord) -> list[CameraRecord]:
  """`cameras` with their c2w in `reference`'s camera frame (reference^-1 @ c2w):
  `reference` itself becomes the identity, as I0 is in fd_jax."""
  to_ref = reference.viewmat
  return [dataclasses.replace(c, c2w=to_ref @ c.c2w) for c in cameras]
