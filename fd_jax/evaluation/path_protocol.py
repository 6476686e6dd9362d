"""The path protocol: methods x scenes evaluated along camera paths that move (translate).

A pure yaw shows no geometry (every yaw view is a homography of I0); views that move do.
`eval.paths` names the paths, each `name=spec` with a spec of named moves
(`fd_jax.completion.paths`, e.g. "forward=forward:0.5:2", "turn_move=turn_right:20:1,
forward:0.4:1"). The evaluation views of a path are its steps: `schedule.Pose`s in I0's
camera frame (camera-to-I0, OpenCV axes, metres), named by `Pose.key`
("ypr+0+0+0_xyz+0+0+0.25"). An orbit is refused (its pivot depends on each scene's depth,
so its ground truth could not be written once).

Per (method, scene), for every path:
  pipeline         the full loop run ALONG THAT PATH (`pipeline.complete(poses=...)`, its
                   own workdir W/runs/{m}/{s}/{path}/), its final scene rendered at the
                   path's views;
  r0_only, warp_inpaint_2d, warp_depth_2d
                   as in the yaw protocol (`runner`), at the path's cameras;
  warp_homography  I0 warped by the ROTATION PART of each pose only (the homography about
                   I0's centre): it ignores the translation, and is exact only for rotations.
Ground truth: root/poses/{key}/{s}.jpg (`replica.pose_truth_path`), rendered by the
synthetic suite's ray tracer on first use (`prepare_truth`). Outputs under W:

  W/results/{m}/{path}/{key}/{s}.png       the method's image at each view
  W/features/{extractor}/{m}/{s}.npz       features [views, d], `views` = "path/key" in
                                           path order (and _gt/ for the ground truth)
  W/records/{m}/{s}.json                   {"paths": {path: {"spec", "views": {key: {psnr,
                                            ssim, psnr_hole, hole_fraction, clip}},
                                            "consistency"}}, "caption", "kind", "label",
                                            "timing_s"(, "pipeline_timing_s": {path: ...})}
The consistency of a path (`view_consistency`) runs over I0's view (key "0", the method's
image at I0) then the steps, consecutive pairs along the path: 3D kinds through their
rendered depth, 2D kinds through I0's depth carried to each view (the exact homography
where a pair shares a centre). `fd_jax.evaluation.path_table` turns the records into the
per-path tables.
"""

from __future__ import annotations

import os
import re
import time
from typing import NamedTuple

import jax
import numpy as np

from fd_jax.completion import paths as paths_lib
from fd_jax.completion import schedule
from fd_jax.data import inputs, readers, replica
from fd_jax.data import writers
from fd_jax.errors import UserError
from fd_jax.evaluation import layout

__all__ = ["EvalPath", "I0_KEY", "eval_paths", "prepare_truth", "view_names", "path_truth",
           "evaluate", "summary"]

I0_KEY = schedule.Pose.yaw(0.0).key  # "0": I0's view, the start of every path
_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


class EvalPath(NamedTuple):
  """A named camera path: its spec and its steps (`schedule.Pose`s in I0's frame)."""
  name: str
  spec: str
  poses: tuple


def eval_paths(eval_cfg) -> list[EvalPath]:
  """The paths of `eval.paths` (a tuple of "name=spec" strings; empty: the yaw
  protocol). Bad entries are UserErrors naming the entry."""
  out = []
  for i, entry in enumerate(eval_cfg.paths, start=1):
    name, sep, spec = str(entry).partition("=")
    name, spec = name.strip(), spec.strip()
    where = f"eval.paths entry {i} {entry!r}"
    if not sep or not name or not spec:
      raise UserError(f"{where}: write 'NAME=SPEC', e.g. 'forward=forward:0.5:2'")
    if not _NAME.match(name) or name == I0_KEY:
      raise UserError(f"{where}: the name {name!r} must be letters, digits, '_', '.' or '-' "
                      "(it names a folder) and not '0'")
    if name in [p.name for p in out]:
      raise UserError(f"{where}: the name {name!r} is used twice; name each path once")
    moves = paths_lib.parse_path(spec, what=where)
    if any(m.name == "orbit" for m in moves):
      raise UserError(f"{where}: an orbit's pivot depends on each scene's depth, so the "
                      "path protocol has no ground truth for it; use translations and turns")
    poses = [schedule.Pose.from_matrix(m) for m in paths_lib.path_transforms(moves)]
    keys = [p.key for p in poses]
    if len(set(keys)) != len(keys) or any(np.allclose(p.matrix, np.eye(4), atol=1e-9)
                                          for p in poses):
      raise UserError(f"{where}: a step repeats a pose (or returns to I0); give a path "
                      "whose steps differ")
    out.append(EvalPath(name, spec, tuple(poses)))
  return out


def view_names(paths) -> list[str]:
  """"path/key" of every evaluation view, paths in order, steps in path order."""
  return [f"{p.name}/{pose.key}" for p in paths for pose in p.poses]


def prepare_truth(data_cfg, root: str, scenes, paths) -> None:
  """Makes sure root/poses/{key}/{s}.jpg exists for every scene and view: rendered for
  the synthetic suite (`data.synthetic`), else a UserError naming the first missing file.
  Every file must be the input's size."""
  from PIL import Image  # pylint: disable=g-import-not-at-top
  poses = {pose.key: pose.matrix for p in paths for pose in p.poses}
  if data_cfg.synthetic:
    n = replica.write_pose_truth(root, scenes, poses, width=int(data_cfg.synthetic_width),
                                 height=int(data_cfg.synthetic_height),
                                 supersample=int(data_cfg.synthetic_supersample))
    if n:
      print(f"wrote {n} ground-truth view(s) of the paths to {root}/poses", flush=True)
  for s in scenes:
    with Image.open(replica.paths(root, s)["input"]) as im:
      size = im.size
    for key in poses:
      f = replica.pose_truth_path(root, key, s)
      if not os.path.isfile(f):
        raise UserError(f"missing file {f} (scene {s}); the path protocol needs the ground "
                        "truth at every view: poses/{key}/{scene}.jpg")
      with Image.open(f) as im:
        if im.size != size:
          raise UserError(f"{f} is {im.size[0]}x{im.size[1]} but the input is "
                          f"{size[0]}x{size[1]}; they must match")


def path_truth(root: str, paths, scene: str) -> dict:
  """{path name: ground truth [steps, H, W, 3]} of a scene."""
  return {p.name: np.stack([readers.load_image(replica.pose_truth_path(root, pose.key, scene))
                            for pose in p.poses]) for p in paths}


def evaluate(ev, pipeline_config, method, scene: str, *, seed: int) -> dict:
  """The record of one method on one scene along every path of `ev.paths` (module doc);
  `ev` is the `runner.SceneEvaluator` that calls it (its per-view machinery), the
  record-exists check done."""
  t0 = time.perf_counter()
  cfg = ev.scene_config(pipeline_config, method, scene)
  truth = path_truth(ev.root, ev.paths, scene)
  h, w = next(iter(truth.values())).shape[1:3]
  cam0 = inputs.dataset_camera(cfg.input, w, h)
  key = jax.random.PRNGKey(int(seed))
  record, timing, made, saved = {"paths": {}}, {}, None, []
  for j, path in enumerate(ev.paths):
    if method.kind == "pipeline":
      made = ev.make(cfg, method, os.path.join(ev.workdir, "runs", method.name, scene,
                                               path.name), poses=list(path.poses))
      timing[path.name] = made.done.metrics["timing_s"]
    elif made is None:  # I0, its caption and R0 do not depend on the path
      made = ev.make(cfg, method, "")
    cams = [cam0] + [p.camera(cam0) for p in path.poses]
    rotations = [cam0] + [schedule.Pose(p.rotation).camera(cam0) for p in path.poses]
    images, holes, depths = ev.images(cfg, method, scene, made, cams, rotations,
                                      jax.random.fold_in(key, j))
    keys = [p.key for p in path.poses]
    entry = {"spec": path.spec, "views": ev.scores(truth[path.name], keys, images[1:],
                                                   holes[1:], made.caption)}
    if ev.consistency is not None:
      entry["consistency"] = ev.consistency_of(method.kind, [I0_KEY] + keys, list(images),
                                               cams, holes, depths)
    record["paths"][path.name] = entry
    for k, image in zip(keys, images[1:]):
      writers.save_png(layout.view_result_path(ev.workdir, method.name, path.name, k, scene),
                       image, compress_level=layout.RESULT_PNG_LEVEL)
    saved.append(images[1:])
  ev.describe(record, method, cfg, made)
  if timing:
    record["pipeline_timing_s"] = timing
  views = np.asarray(view_names(ev.paths))
  stacked_truth = np.concatenate([truth[p.name] for p in ev.paths])
  for name, extract in ev.extractors.items():
    writers.save_npz(layout.feature_path(ev.workdir, name, method.name, scene),
                     features=extract(np.concatenate(saved)), views=views)
    gt = layout.feature_path(ev.workdir, name, "_gt", scene)
    if not os.path.isfile(gt):
      writers.save_npz(gt, features=extract(stacked_truth), views=views)
  record["timing_s"] = round(time.perf_counter() - t0, 2)
  return record


def summary(record: dict, paths) -> str:
  """The log line's PSNR per path and step ("forward 24.10/22.31 ...")."""
  f = lambda v: "n/a" if v is None else f"{v:.2f}"
  return " ".join(f"{p.name} " + "/".join(f(record["paths"][p.name]["views"][pose.key]["psnr"])
                                          for pose in p.poses) for p in paths)
