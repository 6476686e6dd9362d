"""The pose schedule: which cameras the completion loop visits, in which order.

  A `Pose(rotation, translation)` is a camera's pose in the input camera I0's frame (the
  world of the pipeline; OpenCV axes: x right, y down, z forward), i.e. camera-to-I0:
    rotation     [3, 3] (a tuple of 3 row tuples) whose COLUMNS are the camera's x, y, z
                 axes in I0's frame (a proper rotation),
    translation  [3] its centre in I0's frame, metres.
  Its world-to-camera matrix is [R^T | -R^T t] composed with I0's viewmat (`camera`).
  Values are tuples of floats (hashable: poses are dict keys), arrays are converted.

  Constructors (angles in degrees, right-handed about the camera's own axes):
    Pose.yaw(a)    about y: positive turns toward +x (new content enters on the right);
                   `camera_lib.rotate_yaw`, the published poses.
    Pose.pitch(a)  about x: positive looks up (toward -y, as y points down).
    Pose.roll(a)   about z (the optical axis): positive turns the x axis toward +y.
    pose.then(other)        `other` expressed in `pose`'s frame (R1 R2, t1 + R1 t2).
    pose.translated(d)      the centre moved by d [3] metres along the pose's own axes.
    pose.backward(b)        = translated((0, 0, -b)): the published code's `w2c_back`.
    Pose.from_matrix(c2w)   a 4x4 camera-to-I0 matrix (OpenCV axes).
  `is_pure_rotation` (translation zero): the view is a homography of I0 where I0 saw the
  scene, and its image does not depend on depth.

  The published poses (a yaw, then optionally a move backward: `Pose.yaw(a)`,
  `Pose.yaw(a).backward(b)`) carry that parametrisation (`published` = (yaw_deg,
  backward_m)): their cameras are exactly the yaw pipeline's (`rotate_yaw`, then
  `move_backward`), their `yaw_deg` / `backward_m` accessors are those numbers (None / 0
  for other poses), and their keys are the metrics keys ("-30", "10", "back0.2",
  "back0.5_yaw+10") and file tags ("-30", "+10", "back0.2"). Other poses are keyed by
  their intrinsic yaw-pitch-roll angles (R = Ry Rx Rz) and, when translated, their centre:
  "ypr+0+10+0", "ypr+10+0+0_xyz+0.1+0-0.2" (4 decimals; `evaluation_poses` refuses two
  poses with one key).

  Presets (the schedule variants studied by the paper and the published code):
    outward10: 10, -10, 20, -20, 30, -30   (default; each step inpaints a thin strip)
    outward5:  5, -5, 10, -10, ..., 30, -30 (more overlap, more seams)
    ascending: -30, -20, -10, 10, 20, 30   (the order of the paper's tables and of the
               Replica-20 ground-truth files k = 1..7)
    published_script: -10, 10              (the published `main`'s default)
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax.numpy as jnp
import numpy as np

from fd_jax.errors import UserError
from fd_jax.splatting import camera as camera_lib

__all__ = ["Pose", "PRESETS", "poses_from_config", "needs_pivot", "pivot_depth", "plan",
           "check_poses", "evaluation_poses"]

PRESETS = {
    "outward10": (10.0, -10.0, 20.0, -20.0, 30.0, -30.0),
    "outward5": tuple(s * a for a in range(5, 35, 5) for s in (1.0, -1.0)),
    "ascending": (-30.0, -20.0, -10.0, 10.0, 20.0, 30.0),
    "published_script": (-10.0, 10.0),
}

_IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
_ZERO = (0.0, 0.0, 0.0)
_ORTHONORMAL_TOL = 1e-5  # |R^T R - I| a rotation may have (float32 round trips pass)


def _tuple(a) -> tuple:
  """Nested tuples of Python floats (-0.0 becomes 0.0, so keys and hashes agree)."""
  a = np.asarray(a, np.float64)
  return tuple(_tuple(x) for x in a) if a.ndim else float(a) + 0.0


@functools.lru_cache(maxsize=None)
def _yaw_rotation(yaw_deg: float) -> tuple:
  """R of `rotate_yaw`: its matrix's rotation block transposed, float32 values kept."""
  return _tuple(np.asarray(camera_lib.yaw_matrix(yaw_deg), np.float64)[:3, :3].T)


def _axis_rotation(axis: str, deg: float) -> np.ndarray:
  """Right-handed rotation [3, 3] by `deg` about the camera's x or z axis."""
  a = math.radians(deg)
  c, s = math.cos(a), math.sin(a)
  if axis == "x":
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
  return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _backward_translation(rotation: tuple, backward_m: float) -> tuple:
  return _tuple(np.asarray(rotation) @ np.array([0.0, 0.0, -backward_m]))


@dataclasses.dataclass(frozen=True)
class Pose:
  """A camera's pose in I0's frame (camera-to-I0; see the module docstring)."""

  rotation: tuple = _IDENTITY
  translation: tuple = _ZERO
  # (yaw_deg, backward_m) of a published pose (set by `yaw` and `backward`), else None.
  published: tuple | None = None

  def __post_init__(self):
    try:
      r = np.asarray(self.rotation, np.float64)
      t = np.asarray(self.translation, np.float64)
    except (TypeError, ValueError):
      r = t = None
    if r is None or r.shape != (3, 3) or t.shape != (3,) or not (
        np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
      raise UserError("a Pose needs a finite 3x3 rotation and a 3-vector translation, got "
                      f"{self.rotation!r} and {self.translation!r}")
    if (np.abs(r.T @ r - np.eye(3)).max() > _ORTHONORMAL_TOL
        or np.linalg.det(r) <= 0):
      raise UserError(f"a Pose's rotation must be a proper rotation matrix (orthonormal, "
                      f"det +1), got {r.tolist()}")
    object.__setattr__(self, "rotation", _tuple(r))
    object.__setattr__(self, "translation", _tuple(t))
    if self.published is not None:
      yaw, back = (float(x) for x in self.published)
      object.__setattr__(self, "published", (yaw, back))
      if (self.rotation != _yaw_rotation(yaw)
          or self.translation != _backward_translation(self.rotation, back)):
        raise UserError(f"Pose(published={self.published}) does not match its rotation and "
                        "translation; build published poses with Pose.yaw(...).backward(...)")

  # --- constructors ---------------------------------------------------------------------

  @classmethod
  def yaw(cls, yaw_deg: float) -> Pose:
    """Turned by `yaw_deg` about the camera's y axis (positive toward +x); published."""
    yaw_deg = float(yaw_deg)
    return cls(_yaw_rotation(yaw_deg), _ZERO, (yaw_deg, 0.0))

  @classmethod
  def pitch(cls, pitch_deg: float) -> Pose:
    """Turned by `pitch_deg` about the camera's x axis (positive looks up, toward -y)."""
    return cls(_axis_rotation("x", float(pitch_deg)))

  @classmethod
  def roll(cls, roll_deg: float) -> Pose:
    """Turned by `roll_deg` about the optical axis (positive turns x toward +y)."""
    return cls(_axis_rotation("z", float(roll_deg)))

  @classmethod
  def from_matrix(cls, c2w) -> Pose:
    """From a 4x4 camera-to-I0 matrix (OpenCV axes; columns = the camera's axes, then
    its centre). Convert OpenGL / Blender axes first (negate columns 1 and 2)."""
    m = np.asarray(c2w, np.float64)
    if m.shape != (4, 4) or not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0]):
      raise UserError(f"Pose.from_matrix needs a 4x4 camera-to-world matrix with last row "
                      f"(0, 0, 0, 1), got {m.tolist()}")
    return cls(m[:3, :3], m[:3, 3])

  def then(self, other: Pose) -> Pose:
    """`other` applied in this pose's frame: rotation R1 R2, centre t1 + R1 t2."""
    r1 = np.asarray(self.rotation)
    return Pose(r1 @ np.asarray(other.rotation),
                np.asarray(self.translation) + r1 @ np.asarray(other.translation))

  def translated(self, offset) -> Pose:
    """The centre moved by `offset` [3] metres along this pose's own axes."""
    return Pose(self.rotation, np.asarray(self.translation)
                + np.asarray(self.rotation) @ np.asarray(offset, np.float64))

  def backward(self, distance_m: float) -> Pose:
    """Moved `distance_m` metres along its own -z axis (centre t + R (0, 0, -b)). A
    published yaw pose stays a published pose (the published 'backward' pose)."""
    b = float(distance_m)
    if self.published is not None and self.published[1] == 0.0:
      return Pose(self.rotation, _backward_translation(self.rotation, b),
                  (self.published[0], b))
    return self.translated((0.0, 0.0, -b))

  # --- accessors ------------------------------------------------------------------------

  @property
  def yaw_deg(self) -> float | None:
    """The yaw of a published pose; None for other poses."""
    return None if self.published is None else self.published[0]

  @property
  def backward_m(self) -> float:
    """The backward move of a published pose; 0 for other poses (see is_pure_rotation)."""
    return 0.0 if self.published is None else self.published[1]

  @property
  def is_pure_rotation(self) -> bool:
    """The centre is I0's: the view is a homography of I0 (independent of depth)."""
    return self.translation == _ZERO

  @property
  def matrix(self) -> np.ndarray:
    """The 4x4 camera-to-I0 matrix, float64."""
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = self.rotation, self.translation
    return m

  def yaw_pitch_roll(self) -> tuple[float, float, float]:
    """Intrinsic angles (degrees) with R = Ry(yaw) Rx(pitch) Rz(roll), each as `yaw`,
    `pitch` and `roll` turn; pitch in [-90, 90]."""
    r = self.rotation
    pitch = math.asin(max(-1.0, min(1.0, -r[1][2])))
    return (math.degrees(math.atan2(r[0][2], r[2][2])), math.degrees(pitch),
            math.degrees(math.atan2(r[1][0], r[1][1])))

  @property
  def key(self) -> str:
    """Metrics key: '-30', '10', 'back0.2', 'back0.5_yaw+10' for published poses;
    'ypr+0+10+0' (and '_xyz+0.1+0-0.2' when translated) for the others."""
    if self.published is None:
      f = lambda v: f"{round(v, 4) + 0.0:+g}"
      out = "ypr" + "".join(f(a) for a in self.yaw_pitch_roll())
      if not self.is_pure_rotation:
        out += "_xyz" + "".join(f(x) for x in self.translation)
      return out
    yaw, back = self.published
    if back:
      return f"back{back:g}" + (f"_yaw{yaw:+g}" if yaw else "")
    return f"{yaw:g}"

  @property
  def file_tag(self) -> str:
    """File-name tag: '+10', '-30', '+00', '+2.5' for published yaws, else the key."""
    if self.published is None or self.backward_m:
      return self.key
    if float(self.yaw_deg).is_integer():
      return f"{int(self.yaw_deg):+03d}"
    return f"{self.yaw_deg:+g}"

  @property
  def sort_key(self) -> tuple:
    """Published yaws by angle, then published backward poses, then the others by key."""
    if self.published is None:
      return (1, 0.0, 0.0, self.key)
    return (0, self.backward_m, self.yaw_deg, "")

  def __lt__(self, other: Pose) -> bool:
    return self.sort_key < other.sort_key

  # --- the camera -----------------------------------------------------------------------

  def camera(self, cam0: camera_lib.Camera) -> camera_lib.Camera:
    """The camera at this pose: world-to-camera [R^T | -R^T t] @ cam0.viewmat, with
    cam0's intrinsics and size. Published poses take the yaw pipeline's own path
    (`rotate_yaw`, then `move_backward`), so their cameras are those bit for bit."""
    if self.published is not None:
      cam = camera_lib.rotate_yaw(cam0, self.yaw_deg)
      return camera_lib.move_backward(cam, self.backward_m) if self.backward_m else cam
    r = np.asarray(self.rotation)
    m = np.eye(4)
    m[:3, :3] = r.T
    if not self.is_pure_rotation:
      m[:3, 3] = -r.T @ np.asarray(self.translation)
    return dataclasses.replace(cam0, viewmat=jnp.asarray(m, jnp.float32) @ cam0.viewmat)


def _trajectory_poses(schedule_cfg) -> list[Pose]:
  """The cameras of `schedule.trajectory` as poses in I0's frame (module docstring)."""
  from fd_jax.data import trajectory  # pylint: disable=g-import-not-at-top
  frame = schedule_cfg.trajectory_frame
  if frame not in ("i0", "first"):
    raise UserError(f"schedule.trajectory_frame {frame!r} is unknown; use i0 (the file's "
                    "world is I0's camera frame) or first (its first camera is I0)")
  records = trajectory.read_trajectory(schedule_cfg.trajectory)
  if frame == "first":
    records = trajectory.relative_to(records, records[0])[1:]
    if not records:
      raise UserError(f"schedule.trajectory {schedule_cfg.trajectory} holds one camera, which "
                      "trajectory_frame=first makes I0: give at least two")
  # I0's own camera (a run's transforms.json starts with it) is the input, not a pose.
  records = [r for r in records if not np.allclose(r.c2w, np.eye(4), atol=1e-6)]
  if not records:
    raise UserError(f"schedule.trajectory {schedule_cfg.trajectory} holds only I0's camera; "
                    "give cameras that move")
  return _distinct([Pose.from_matrix(r.c2w) for r in records],
                   f"schedule.trajectory {schedule_cfg.trajectory}")


def _distinct(poses, what: str) -> list[Pose]:
  keys = [p.key for p in poses]
  for i, k in enumerate(keys):
    if k in keys[:i]:
      raise UserError(f"{what}: camera {i} repeats camera {keys.index(k)} (pose {k}); "
                      "visit each pose once")
  return poses


def needs_pivot(schedule_cfg) -> bool:
  """Whether the schedule's poses depend on the scene's depth (an `orbit` about I0's
  median depth)."""
  if schedule_cfg.trajectory or not schedule_cfg.path:
    return False
  from fd_jax.completion import paths  # pylint: disable=g-import-not-at-top
  return (not float(schedule_cfg.orbit_pivot_m) > 0
          and any(m.name == "orbit" for m in paths.parse_path(schedule_cfg.path,
                                                               what="schedule.path")))


def pivot_depth(schedule_cfg, depth, *, default: float) -> float:
  """The orbit pivot: `orbit_pivot_m`, else the median of I0's valid depth [H, W] (metres),
  else `default` (depth.constant) when I0 has none."""
  if float(schedule_cfg.orbit_pivot_m) > 0:
    return float(schedule_cfg.orbit_pivot_m)
  if depth is not None:
    valid = np.asarray(depth)[np.isfinite(depth) & (np.asarray(depth) > 0)]
    if valid.size:
      return float(np.median(valid))
  return float(default)


def poses_from_config(schedule_cfg, *, pivot: float | None = None) -> list[Pose]:
  """The visited poses: `trajectory`'s cameras, or `path`'s steps, or `angles` (or the
  named `preset`) then the backward pose if any. `pivot`: the orbit pivot in metres
  (`pivot_depth`); without it a path that needs one is only checked (poses about 1 m)."""
  if schedule_cfg.trajectory and schedule_cfg.path:
    raise UserError("schedule.trajectory and schedule.path are both set; give one camera "
                    "path")
  if schedule_cfg.trajectory:
    return _trajectory_poses(schedule_cfg)
  if schedule_cfg.path:
    from fd_jax.completion import paths  # pylint: disable=g-import-not-at-top
    moves = paths.parse_path(schedule_cfg.path, what="schedule.path")
    if pivot is None:
      pivot = float(schedule_cfg.orbit_pivot_m) if float(schedule_cfg.orbit_pivot_m) > 0 else 1.0
    return _distinct([Pose.from_matrix(m) for m in paths.path_transforms(moves,
                                                                         pivot_depth=pivot)],
                     f"schedule.path {schedule_cfg.path!r}")
  if schedule_cfg.preset:
    if schedule_cfg.preset not in PRESETS:
      raise UserError(f"unknown schedule.preset {schedule_cfg.preset!r}; choose one of "
                      f"{', '.join(sorted(PRESETS))} or leave it empty to use schedule.angles")
    angles = PRESETS[schedule_cfg.preset]
  else:
    angles = tuple(schedule_cfg.angles)
  try:
    angles = [float(a) for a in angles]
  except (TypeError, ValueError):
    raise UserError(f"schedule.angles must be numbers in degrees, got {angles!r}") from None
  if not angles:
    raise UserError("schedule.angles is empty; give at least one yaw angle, e.g. '(10,-10)'")
  for a in angles:
    if not -90.0 < a < 90.0:
      raise UserError(f"yaw angle {a:g} is outside (-90, 90) degrees")
  if len(set(angles)) != len(angles):
    raise UserError(f"schedule.angles {tuple(angles)} repeats an angle; give each once")
  poses = [Pose.yaw(a) for a in angles]
  back = float(schedule_cfg.backward)
  if back < 0:
    raise UserError(f"schedule.backward must be >= 0 metres, got {back:g}")
  if back:
    poses.append(Pose.yaw(0.0).backward(back))
  return poses


def plan(config, poses, load_view):
  """(visited poses, evaluation poses, I0's view) of a run: `poses` (a user's list) or
  the config's schedule; `load_view(eval_poses)` loads I0 (`inputs.load_input`). An orbit
  about I0's median depth loads I0 first (its poses need the depth)."""
  view = None
  if poses is not None:
    poses = check_poses(poses)
  elif needs_pivot(config.schedule):
    view = load_view(())  # a path's poses are not the dataset's yaw views: no ground truth
    poses = poses_from_config(config.schedule, pivot=pivot_depth(
        config.schedule, view.depth, default=float(config.depth.constant)))
  else:
    poses = poses_from_config(config.schedule)
  eval_poses = evaluation_poses(poses, backward_m=float(config.output.eval_backward))
  return poses, eval_poses, view if view is not None else load_view(eval_poses)


def check_poses(poses) -> list[Pose]:
  """A user's pose list (e.g. `pipeline.complete(poses=...)`): a non-empty list of
  distinct `Pose`s with distinct keys; returned as a list."""
  poses = list(poses)
  if not poses or not all(isinstance(p, Pose) for p in poses):
    raise UserError(f"poses must be a non-empty list of schedule.Pose, got {poses!r}")
  if len(set(poses)) != len(poses):
    raise UserError(f"poses {[p.key for p in poses]} repeat a pose; give each once")
  evaluation_poses(poses)  # keys must be unique
  return poses


def evaluation_poses(poses, *, backward_m: float = 0.0) -> list[Pose]:
  """The visited poses plus the input pose, sorted (`Pose.sort_key`: yaws first, then
  backward poses, then other poses by key).

  With `backward_m` > 0, every published yaw (and 0) is also evaluated after moving back
  that far: a translated view, where the geometry of completed regions shows (a pure
  rotation shows none of it). Two distinct poses with one key are a UserError.
  """
  out = set(poses) | {Pose.yaw(0.0)}
  if backward_m:
    out |= {p.backward(float(backward_m)) for p in list(out)
            if p.published is not None and not p.backward_m}
  out = sorted(out)
  keys = {}
  for p in out:
    if p.key in keys:
      raise UserError(f"poses {keys[p.key]} and {p} share the key {p.key!r}; give poses "
                      "that differ by more than 1e-4 degrees or metres")
    keys[p.key] = p
  return out
