"""The Replica-20 evaluation layout: paths, scene listing, and a synthetic suite in it.

  root/input/{s}_4.jpg                 input view of scene s (1200x680 for Replica)
  root/gt/{angle}/{s}_{k}.jpg          ground truth at yaw `angle` in -30..30 (no 0),
                                       k = angle / 10 + 4 (so k = 1..7, 4 = the input)
  root/input/image_prompt_mapping.json optional {"{s}_4.jpg": caption}
  root/depth/{s}_4.npy                 optional (an fd_jax extension): metric depth of
                                       the input view, camera z in metres
  root/poses/{key}/{s}.jpg             optional (an fd_jax extension, the path protocol):
                                       ground truth at a general pose, keyed by
                                       `schedule.Pose.key` ("ypr+0+0+0_xyz+0+0+0.25");
                                       the synthetic suite writes them on demand
Yaw is about the camera's own y axis, positive toward +x, no translation.
Replica intrinsics: fx = fy = 600, principal point (599.5, 339.5) in the convention
with INTEGER pixel centres; fd_jax puts pixel centres at +0.5, so it is (600, 340) here.
Images of another size get these intrinsics scaled to their size.
"""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np

from fd_jax.data import writers
from fd_jax.splatting import camera as camera_lib

__all__ = ["SIZE", "INTRINSICS", "ANGLES", "scaled_intrinsics", "paths", "scenes",
           "require_scenes", "suite_camera", "pose_truth_path", "camera_at",
           "write_synthetic_suite", "write_pose_truth"]

SIZE = (1200, 680)  # width, height
INTRINSICS = (600.0, 600.0, 599.5 + 0.5, 339.5 + 0.5)  # fx, fy, cx, cy (+0.5 centres)
ANGLES = (-30.0, -20.0, -10.0, 10.0, 20.0, 30.0)


def scaled_intrinsics(width: int, height: int) -> tuple[float, float, float, float]:
  """Replica's (fx, fy, cx, cy) scaled per axis to a width x height image."""
  sx, sy = width / SIZE[0], height / SIZE[1]
  return (INTRINSICS[0] * sx, INTRINSICS[1] * sy, INTRINSICS[2] * sx, INTRINSICS[3] * sy)


def paths(root: str, scene: str) -> dict:
  """{'input', 'gt': {angle: path}, 'captions', 'depth'} of one scene (not checked)."""
  gt = {a: os.path.join(root, "gt", f"{int(a)}", f"{scene}_{int(a) // 10 + 4}.jpg")
        for a in ANGLES}
  return {"input": os.path.join(root, "input", f"{scene}_4.jpg"), "gt": gt,
          "captions": os.path.join(root, "input", "image_prompt_mapping.json"),
          "depth": os.path.join(root, "depth", f"{scene}_4.npy")}


def pose_truth_path(root: str, key: str, scene: str) -> str:
  """root/poses/{key}/{scene}.jpg: the ground truth of `scene` at the pose keyed `key`."""
  return os.path.join(root, "poses", key, f"{scene}.jpg")


def require_scenes(root: str, what: str) -> list[str]:
  """`scenes(root)`, or a UserError naming `what` (the config field) when `root` is not
  a folder or holds no scene."""
  from fd_jax.errors import UserError  # pylint: disable=g-import-not-at-top
  if not os.path.isdir(root):
    raise UserError(f"{what} {root!r} is not a folder")
  found = scenes(root)
  if not found:
    raise UserError(f"{root} has no input/{{scene}}_4.jpg images: it is empty or not in the "
                    "Replica-20 layout (see the README)")
  return found


def scenes(root: str) -> list[str]:
  """Scene ids of a folder in this layout (from input/{s}_4.jpg), sorted."""
  folder = os.path.join(root, "input")
  if not os.path.isdir(folder):
    return []
  ids = [n[:-len("_4.jpg")] for n in os.listdir(folder) if n.endswith("_4.jpg")]
  return sorted(ids, key=lambda s: (len(s), s))


def _save_jpeg(path: str, image: np.ndarray) -> None:
  from PIL import Image  # pylint: disable=g-import-not-at-top
  os.makedirs(os.path.dirname(path), exist_ok=True)
  with writers.atomic_write(path) as f:
    Image.fromarray(writers.to_uint8(image)).save(f, format="JPEG", quality=95)


def suite_camera(width: int, height: int):
  """The input camera of every synthetic-suite room: the rooms' default pose with
  Replica's intrinsics scaled to width x height (what the reader assumes)."""
  from fd_jax.data import synthetic  # pylint: disable=import-outside-toplevel
  intrinsics = zip(("fx", "fy", "cx", "cy"), scaled_intrinsics(width, height))
  return dataclasses.replace(synthetic.default_camera(width=width, height=height),
                             **{k: np.float32(v) for k, v in intrinsics})


def write_synthetic_suite(root: str, seeds, *, width: int = 1200, height: int = 680,
                          supersample: int = 3, only=None) -> list[str]:
  """Writes rooms of `fd_jax.data.synthetic` (one scene per seed) in this layout.

  Cameras have the Replica intrinsics scaled per axis to width x height (what the
  reader assumes); depth/ holds the exact input depth. The caption mapping lists every
  seed of `seeds`; `only` (a subset) limits which scenes are rendered, so parallel
  shards can each write their own scenes and the same mapping. Returns the scene ids.
  """
  # Imported here so that reading the layout does not load the room generator.
  from fd_jax.data import synthetic  # pylint: disable=import-outside-toplevel
  cam = suite_camera(width, height)
  captions_file = paths(root, "")["captions"]
  captions = {}
  if os.path.isfile(captions_file):
    with open(captions_file, encoding="utf-8") as f:
      captions = json.load(f)
  ids = []
  render = None if only is None else {str(int(x)) for x in only}
  for seed in seeds:
    s = str(int(seed))
    room = synthetic.make_room(int(seed))
    captions[f"{s}_4.jpg"] = synthetic.describe(room)
    ids.append(s)
    if render is not None and s not in render:
      continue
    p = paths(root, s)
    image, depth = synthetic.render_view(room, cam, supersample=supersample)
    os.makedirs(os.path.dirname(p["depth"]), exist_ok=True)
    with writers.atomic_write(p["depth"]) as f:
      np.save(f, depth)
    for a, path in p["gt"].items():
      _save_jpeg(path, synthetic.render_view(room, camera_lib.rotate_yaw(cam, a),
                                             supersample=supersample)[0])
    _save_jpeg(p["input"], image)  # last: the scene is listed once it is complete
  os.makedirs(os.path.join(root, "input"), exist_ok=True)
  writers.save_json(captions_file, captions)
  return ids


def camera_at(cam0, c2w):
  """`cam0` moved to the pose `c2w` (float [4, 4], camera-to-cam0, OpenCV axes): the
  world-to-camera viewmat inv(c2w) @ cam0.viewmat (as `schedule.Pose.camera`)."""
  m = np.linalg.inv(np.asarray(c2w, np.float64))
  viewmat = m @ np.asarray(cam0.viewmat, np.float64)
  return dataclasses.replace(cam0, viewmat=viewmat.astype(np.float32))


def write_pose_truth(root: str, scenes, poses: dict, *, width: int, height: int,
                     supersample: int = 3) -> int:
  """Renders the synthetic rooms `scenes` (ids = seeds) at `poses` ({key: camera-to-I0
  [4, 4]}) into root/poses/{key}/{s}.jpg, the files that are missing; each camera is the
  suite's input camera (`suite_camera`) moved by the pose, so the ray tracer gives the
  exact view. Returns the number of files written."""
  from fd_jax.data import synthetic  # pylint: disable=import-outside-toplevel
  cam = suite_camera(width, height)
  written = 0
  for s in scenes:
    todo = {k: m for k, m in poses.items() if not os.path.isfile(pose_truth_path(root, k, s))}
    if not todo:
      continue
    room = synthetic.make_room(int(s))
    for k, m in todo.items():
      image = synthetic.render_view(room, camera_at(cam, m), supersample=supersample)[0]
      _save_jpeg(pose_truth_path(root, k, s), image)
      written += 1
  return written
