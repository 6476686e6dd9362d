"""The pose schedule: which cameras the completion loop visits, in which order.

  A `Pose` is a yaw about the input camera's own y axis (degrees, positive turns toward
  +x, so new content enters on the right of the image) followed by an optional move
  backward along the camera's -z axis (metres, the published code's `w2c_back`).
  Poses are relative to the input camera I0 (the world origin of the pipeline).
  Each pose has a `key`, used for metrics ("-30", "10", "back0.2") and file names
  ("-30", "+10", "back0.2").

  Presets (the schedule variants studied by the paper and the published code):
    outward10: 10, -10, 20, -20, 30, -30   (default; each step inpaints a thin strip)
    outward5:  5, -5, 10, -10, ..., 30, -30 (more overlap, more seams)
    ascending: -30, -20, -10, 10, 20, 30   (the order of the paper's tables and of the
               Replica-20 ground-truth files k = 1..7)
    published_script: -10, 10              (the published `main`'s default)
"""

from __future__ import annotations

import dataclasses

from fd_jax.errors import UserError
from fd_jax.splatting import camera as camera_lib

__all__ = ["Pose", "PRESETS", "poses_from_config", "evaluation_poses"]

PRESETS = {
    "outward10": (10.0, -10.0, 20.0, -20.0, 30.0, -30.0),
    "outward5": tuple(s * a for a in range(5, 35, 5) for s in (1.0, -1.0)),
    "ascending": (-30.0, -20.0, -10.0, 10.0, 20.0, 30.0),
    "published_script": (-10.0, 10.0),
}


@dataclasses.dataclass(frozen=True, order=True)
class Pose:
  yaw_deg: float
  backward_m: float = 0.0

  @property
  def key(self) -> str:
    """Metrics key: the yaw as '%g' ('-30', '10'), or 'back0.2' for a backward pose."""
    if self.backward_m:
      return f"back{self.backward_m:g}" + (f"_yaw{self.yaw_deg:+g}" if self.yaw_deg else "")
    return f"{self.yaw_deg:g}"

  @property
  def file_tag(self) -> str:
    """File-name tag: '+10', '-30', '+00', '+2.5', or the backward key."""
    if self.backward_m:
      return self.key
    if float(self.yaw_deg).is_integer():
      return f"{int(self.yaw_deg):+03d}"
    return f"{self.yaw_deg:+g}"

  def camera(self, cam0: camera_lib.Camera) -> camera_lib.Camera:
    cam = camera_lib.rotate_yaw(cam0, self.yaw_deg)
    return camera_lib.move_backward(cam, self.backward_m) if self.backward_m else cam


def poses_from_config(schedule_cfg) -> list[Pose]:
  """The visited poses: `angles` (or the named `preset`), then the backward pose if any."""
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
  poses = [Pose(a) for a in angles]
  back = float(schedule_cfg.backward)
  if back < 0:
    raise UserError(f"schedule.backward must be >= 0 metres, got {back:g}")
  if back:
    poses.append(Pose(0.0, back))
  return poses


def evaluation_poses(poses, *, backward_m: float = 0.0) -> list[Pose]:
  """The visited poses plus the input pose, sorted (yaw first, backward poses last).

  With `backward_m` > 0, every yaw (and 0) is also evaluated after moving back that far:
  a translated view, where the geometry of completed regions shows (a pure rotation
  shows none of it).
  """
  out = set(poses) | {Pose(0.0)}
  if backward_m:
    out |= {Pose(p.yaw_deg, float(backward_m)) for p in list(out) if not p.backward_m}
  return sorted(out, key=lambda p: (p.backward_m, p.yaw_deg))
