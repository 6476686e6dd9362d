"""Where an evaluation workdir keeps things (shared by the runner and the table):
  records/{method}/{scene}.json            per-scene metrics
  results/{method}/{angle}/{scene}.png     each method's render at each angle
  results/{method}/{path}/{key}/{scene}.png  ... at each view of a path (the path
                                           protocol; key = `schedule.Pose.key`)
  features/{extractor}/{method}/{scene}.npz  FID / CLIP features of those renders
Angles are keyed '-30', '+10' (`angle_key`).
"""

from __future__ import annotations

import os

__all__ = ["angle_key", "record_path", "result_path", "view_result_path", "feature_path",
           "RESULT_PNG_LEVEL"]

# zlib level of the result PNGs (`writers.save_png`): the same pixels as PIL's default 6,
# ~0.08 s instead of ~0.24 s a 1200x680 image, files ~12 % larger.
RESULT_PNG_LEVEL = 1


def angle_key(angle: float) -> str:
  """'-30', '+10': the folder and table key of an angle."""
  return f"{int(round(angle)):+03d}"


def record_path(workdir, method, scene):
  return os.path.join(workdir, "records", method, f"{scene}.json")


def result_path(workdir, method, angle, scene):
  return os.path.join(workdir, "results", method, angle_key(angle), f"{scene}.png")


def view_result_path(workdir, method, path, key, scene):
  return os.path.join(workdir, "results", method, path, key, f"{scene}.png")


def feature_path(workdir, extractor, method, scene):
  return os.path.join(workdir, "features", extractor, method, f"{scene}.npz")
