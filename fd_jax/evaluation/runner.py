"""The evaluation protocol: methods x scenes of a Replica-20-layout folder -> per-scene records.

For every scene s and method m, the method turns the input view of s into an image at
each evaluation angle a (yaw in degrees, -30..30 without 0), rendered at the
ground-truth resolution with the dataset's camera (`inputs.dataset_camera`). Outputs,
under the evaluation workdir W (each file written atomically; the record last, so a
record means the (method, scene) is complete and a re-run skips it):

  W/results/{m}/{a:+03d}/{s}.png           the method's image (what FID sees)
  W/features/{extractor}/{m}/{s}.npz       features [angles, d] of those images
  W/features/{extractor}/_gt/{s}.npz       features of the ground truth
  W/records/{m}/{s}.json                   {"angles": {a: {psnr, ssim, psnr_hole,
                                            hole_fraction, clip}}, "consistency",
                                            "caption", "timing_s"}
  W/runs/{m}/{s}/                          the pipeline's own workdir (pipeline methods;
                                            removed once the record is written unless
                                            `keep_runs`, eval.keep_runs: the tables and the
                                            report read none of it)

Method kinds (`Method.kind`):
  pipeline         the full FlashDreamer loop (fd_jax.completion.pipeline) with the method's config
                   overrides; the final scene is rendered at each angle.
  r0_only          the input-only scene R0 (made by the configured predictor:
                   `predictor.backend`, geometric by default) rendered at each angle;
                   holes stay black. Its record's label says which predictor made R0
                   ("R0 only (geometric)"). `flash3d_only`, its old name, is a
                   deprecated alias (kind and method name) that warns.
  warp_inpaint_2d  no 3D merge: R0's render at each angle with its hole inpainted
                   directly (the pipeline's inpainter and prompt), angle by angle.
  warp_homography  I0 at its own resolution warped exactly by the rotation's homography,
                   the uncovered part (dilated by `mask.dilate_px`) inpainted likewise.
  warp_depth_2d    I0 at its own resolution forward-warped through its depth (the
                   depth R0 was placed on, carried to that resolution by
                   `depth_warp.resample_depth`) with a z-buffer (`depth_warp.warp_depth_2d`,
                   contributions within `reproject.rel_tol` blended; the configs set
                   0.12 for this method), the hole dilated and inpainted likewise.
The 2D kinds seed the inpainter per angle from `seed` (fold_in of the angle's index).
The hole of psnr_hole is where R0 does not cover the view (rendered alpha below
`mask.alpha_threshold`), the same region for every method of a scene.
With consistency settings (`config.consistency.enabled`), each record also holds the
multi-view consistency of the method's views in ascending angle order
(`fd_jax.evaluation.view_consistency`): the 3D kinds through their rendered depth, the 2D
kinds through the exact homography (pure rotations) or I0's depth carried to the view.
`fd_jax.evaluation.table` turns the records into the table. With `eval.paths` the views
are the steps of camera paths instead (`fd_jax.evaluation.path_protocol`, its layout and
records; `path_table`).
`run` hands the (method, scene) units (`EvalUnit`) to `eval.executor` (`fd_jax.executor`:
local, or one Ray task each); `evaluate_unit` is the body of either.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
import uuid
from typing import NamedTuple

import jax
import ml_collections
import numpy as np

from fd_jax import backends
from fd_jax import executor as executor_lib
from fd_jax.completion import masking, pipeline, reproject, stages
from fd_jax.completion.renderer import Renderer
from fd_jax.data import inputs, replica
from fd_jax.data import readers
from fd_jax.data import workdir as workdir_lib
from fd_jax.data import writers
from fd_jax.errors import UserError
from fd_jax.progress import ProgressLog
from fd_jax.evaluation import depth_warp, metrics, path_protocol, path_table
# The methods live in fd_jax.evaluation.methods; re-exported here, where callers find them.
from fd_jax.evaluation.methods import (DEPRECATED, KINDS, TWO_D_KINDS as _2D_KINDS, Method,
                                       apply_overrides, method_from_config, method_label,
                                       methods_from_config)
from fd_jax.evaluation import table as eval_table
from fd_jax.evaluation import view_consistency
from fd_jax.evaluation.layout import (RESULT_PNG_LEVEL, angle_key, feature_path, record_path,
                                      result_path)
from fd_jax.splatting import camera as camera_lib

__all__ = ["KINDS", "DEPRECATED", "Method", "method_label", "method_from_config",
           "methods_from_config", "apply_overrides", "shard", "select_scenes", "check_dataset", "angle_key", "SceneEvaluator",
           "EvalJob", "EvalUnit", "evaluate_unit", "record_path", "result_path", "feature_path"]

def shard(items, index: int, num: int) -> list:
  """Items index, index + num, ...: shards are disjoint and together cover `items`."""
  if num < 1 or not 0 <= index < num:
    raise UserError(f"eval.shard_index={index} must be in [0, eval.num_shards={num})")
  return list(items)[index::num]


def synthetic_seeds(data_cfg) -> list[int]:
  """The rooms of the synthetic suite: `synthetic_count` seeds from `synthetic_first_seed`."""
  first = int(data_cfg.synthetic_first_seed)
  return list(range(first, first + int(data_cfg.synthetic_count)))


def _requested(data_cfg, default) -> list[str]:
  """`data.scenes` (comma list) or else `default`, first `num_scenes`."""
  out = [s.strip() for s in str(data_cfg.scenes).split(",") if s.strip()] or list(default)
  return out[:int(data_cfg.num_scenes)] if int(data_cfg.num_scenes) > 0 else out


def select_scenes(root: str, data_cfg) -> list[str]:
  """The scenes of `root` named by `data.scenes` (comma list; '' = all), first `num_scenes`.

  For the synthetic suite (`data.synthetic`) "all" means its seeds (`synthetic_count`
  from `synthetic_first_seed`), not every room a folder written by a larger run holds.
  The suite's rooms need not all be written yet: each shard writes its own
  (`dataset_root`), so its seeds count as available.
  """
  available = replica.require_scenes(root, "data.root")
  wanted = [s.strip() for s in str(data_cfg.scenes).split(",") if s.strip()]
  synthetic = bool(getattr(data_cfg, "synthetic", False))
  seeds = [str(s) for s in synthetic_seeds(data_cfg)] if synthetic else []
  missing = [s for s in wanted if s not in available and s not in seeds]
  if missing:
    raise UserError(f"scene(s) {', '.join(missing)} not in {root} (input/{{scene}}_4.jpg); "
                    f"it has {', '.join(available)}")
  return _requested(data_cfg, seeds if synthetic else available)


def check_dataset(root: str, scenes, angles, *, captions: bool) -> tuple[int, int]:
  """Every input and ground-truth file of `scenes` exists and all share one size.

  Reads only the image headers. Returns (width, height); raises UserError naming the
  first bad file. `captions`: the caption mapping file is needed and must list them.
  """
  from PIL import Image  # pylint: disable=g-import-not-at-top
  size, first = None, None
  for s in scenes:
    p = replica.paths(root, s)
    files = [p["input"]] + [p["gt"][a] for a in angles]
    for f in files:
      if not os.path.isfile(f):
        raise UserError(f"missing file {f} (scene {s}); every scene needs input/{s}_4.jpg and "
                        f"gt/{{angle}}/{s}_{{k}}.jpg for the evaluation angles")
      try:
        with Image.open(f) as im:
          wh = im.size
      except OSError:
        raise UserError(f"{f} is not a readable image") from None
      if size is None:
        size, first = wh, f
      elif wh != size:
        raise UserError(f"{f} is {wh[0]}x{wh[1]} but {first} is {size[0]}x{size[1]}; every "
                        "input and ground-truth image must have one size")
  if captions:
    path = replica.paths(root, "")["captions"]
    if not os.path.isfile(path):
      raise UserError(f"caption mapping file {path} missing; add it or use "
                      "--config.pipeline.caption.backend=static")
    mapping = backends.MappingCaptioner(path).mapping  # its JSON checks and messages
    lacking = [s for s in scenes if f"{s}_4.jpg" not in mapping]
    if lacking:
      raise UserError(f"{path} has no caption for {', '.join(f'{s}_4.jpg' for s in lacking)}")
  return size


class _Made(NamedTuple):
  """What a method's views start from (`SceneEvaluator.make`): caption, R0, final scene
  (pipeline) or I0's view and R0's depth (other kinds), the pipeline's `Completion`."""
  caption: str
  r0: object
  final: object
  view: object
  depth0: object
  done: object


def _fmt_db(value) -> str:
  return "n/a" if value is None else f"{value:.2f}"


class SceneEvaluator:
  """Runs methods on scenes of one dataset and writes their results and records.

  `extractors`: {name: FeatureExtractor} for the distribution metrics (features of the
  results and of the ground truth are saved for `eval_table`); `clip`: a
  `features.CLIPEmbedder` or None (then records hold no clip score); `consistency`: a
  `view_consistency.ConsistencySettings` or None (then records hold no consistency).
  `keep_runs`: keep each pipeline method's own workdir W/runs/{m}/{s}/ (~150 MB at
  1200x680) instead of removing it once the record is written.
  """

  def __init__(self, root: str, workdir: str, angles, *, paths=(), extractors=None, clip=None,
               consistency=None, log=print, keep_runs: bool = False):
    self.root, self.workdir = root, workdir
    self.keep_runs = bool(keep_runs)
    self.angles = [float(a) for a in angles]
    self.paths = list(paths)  # path_protocol.EvalPaths: the path protocol instead
    self.extractors = dict(extractors or {})
    self.clip = clip
    self.consistency = consistency
    self.log = log
    self._truth = {}
    # One per render settings: compiled functions are shared, and renders of a scene
    # still alive at a camera it was rendered at are remembered (`Renderer`).
    self._renderers = {}
    self._made = None  # (config JSON, _Made): the last method's R0, caption, I0 and depth

  # -- ground truth ---------------------------------------------------------------------

  def truth(self, scene: str) -> np.ndarray:
    """Ground-truth views [angles, H, W, 3] of a scene (cached for the last scene)."""
    if scene not in self._truth:
      p = replica.paths(self.root, scene)
      self._truth = {scene: np.stack([readers.load_image(p["gt"][a]) for a in self.angles])}
    return self._truth[scene]

  def _save_truth_features(self, scene):
    for name, extract in self.extractors.items():
      path = feature_path(self.workdir, name, "_gt", scene)
      if not os.path.isfile(path):
        writers.save_npz(path, features=extract(self.truth(scene)),
                        angles=np.asarray(self.angles))

  # -- methods ------------------------------------------------------------------------

  def scene_config(self, pipeline_config, method, scene):
    cfg = apply_overrides(pipeline_config, method.overrides)
    with cfg.unlocked():
      cfg.input.dataset, cfg.input.scene = self.root, str(scene)
    return cfg

  def _cameras(self, cfg, scene):
    h, w = self.truth(scene).shape[1:3]
    cam = inputs.dataset_camera(cfg.input, w, h)
    return [camera_lib.rotate_yaw(cam, a) for a in self.angles]

  def _initial(self, cfg, view):
    """(R0, I0's depth it was placed on)."""
    return stages.initial_scene(cfg, view, stages.make_predictor(cfg))

  def _renderer(self, cfg) -> Renderer:
    settings = (cfg.render.tile_size, cfg.render.eps2d, cfg.render.capacity_margin,
                tuple(cfg.render.background))
    if settings not in self._renderers:
      self._renderers[settings] = Renderer(cfg, remember=True)
    return self._renderers[settings]

  def _native(self, cfg, scene):
    """(I0 at its own resolution [H, W, 3], its dataset camera)."""
    native = readers.load_image(replica.paths(self.root, scene)["input"])
    return native, inputs.dataset_camera(cfg.input, native.shape[1], native.shape[0])

  def make(self, cfg, method: Method, run_dir: str, poses=None) -> _Made:
    """What a method's views start from: the pipeline's run (visiting `poses`, or the
    config's schedule when None) or, for the other kinds, I0, its caption and R0. The
    methods of one config and scene share one start: the other kinds take the R0 (and
    caption) of a pipeline run before them, or of the kind before them, so R0 is
    predicted once a scene and its renders at the views (remembered by the renderer)
    serve every method."""
    key = cfg.to_json_best_effort(sort_keys=True)  # input.dataset and input.scene included
    if method.kind == "pipeline":
      self._made = None  # the last scene's R0 (and its remembered renders) go first
      done = pipeline.complete(cfg, run_dir, renderer=self._renderer(cfg), poses=poses)
      self._made = (key, _Made(done.caption, done.initial_scene, None, done.view,
                               done.initial_depth, None))
      return _Made(done.caption, done.initial_scene, done.scene, None, None, done)
    if self._made is None or self._made[0] != key:
      self._made = None  # the last scene's R0 (and its remembered renders) go first
      view = inputs.load_input(cfg.input, [])
      caption = backends.make_backend(backends.CAPTIONERS, "caption", cfg.caption.backend,
                                      cfg)(view.image, image_name=view.name)
      r0, depth0 = self._initial(cfg, view)
      self._made = (key, _Made(caption, r0, None, view, depth0, None))
    return self._made[1]

  def images(self, cfg, method: Method, scene: str, made: _Made, cams, rotation_cams,
              key):
    """(images [n, H, W, 3] as saved (8-bit values), R0's holes [n] of [H, W] bool, the
    depths the consistency warps through (None: every pair a rotation of a 2D method))
    of a method at `cams`; `rotation_cams`: their rotation-only cameras (about I0's
    centre) that `warp_homography` warps to (the cameras themselves for pure rotations)."""
    renderer = self._renderer(cfg)
    carried = None  # I0 forward-warped to each view (its image, depth and hole)
    if method.kind == "warp_depth_2d" or (self.consistency is not None
                                          and method.kind in _2D_KINDS
                                          and not _all_rotations(cams)):
      # I0 at its own resolution (the views'), the working depth carried to it: the
      # working copy would cost 1-2 dB on the seen region (docs/evaluation.md).
      native, cam_native = self._native(cfg, scene)
      rel_tol = float(cfg.reproject.rel_tol)
      depth = depth_warp.resample_depth(made.depth0, made.view.camera, cam_native,
                                        rel_tol=rel_tol)
      carried = [depth_warp.warp_depth_2d(native, depth, cam_native, cam, rel_tol=rel_tol)
                 for cam in cams]
    inpainter = None
    if method.kind == "warp_homography":  # I0 at its own resolution, warped exactly
      native, cam_native = self._native(cfg, scene)
    if method.kind in _2D_KINDS:
      inpainter = backends.make_backend(backends.INPAINTERS, "inpaint", cfg.inpaint.backend,
                                        cfg)
    caption = made.caption
    images, holes, depths = [], [], []
    for i, cam in enumerate(cams):
      out0 = renderer(made.r0, cam)
      holes.append(~np.asarray(masking.coverage_mask(out0.alpha,
                                                     threshold=cfg.mask.alpha_threshold)))
      if method.kind == "pipeline":
        out = renderer(made.final, cam)
        image = out.rgb
        depths.append(out.depth)  # expected depth / alpha
      elif method.kind == "r0_only":
        image = out0.rgb
        depths.append(out0.depth)
      elif method.kind == "warp_depth_2d":
        hole = np.asarray(masking.dilate(carried[i].hole, pixels=int(cfg.mask.dilate_px)))
        s = stages.host_seed(jax.random.fold_in(key, i))
        image = np.where(hole[..., None],
                         inpainter(carried[i].image, hole, prompt=caption, seed=s),
                         carried[i].image)
      elif method.kind == "warp_homography":
        warped, seen = reproject.warp_rotation(native, cam_native, rotation_cams[i])
        hole = np.asarray(masking.dilate(~seen, pixels=int(cfg.mask.dilate_px)))
        s = stages.host_seed(jax.random.fold_in(key, i))
        image = np.where(hole[..., None], inpainter(warped, hole, prompt=caption, seed=s),
                         warped)
      else:
        hole = np.asarray(masking.hole_mask(out0.alpha, threshold=cfg.mask.alpha_threshold,
                                            dilate_px=cfg.mask.dilate_px))
        s = stages.host_seed(jax.random.fold_in(key, i))
        image = inpainter(out0.rgb, hole, prompt=caption, seed=s)
      images.append(np.clip(np.asarray(image, np.float32), 0.0, 1.0))
    images = np.stack(images)
    # What is scored is what is saved: 8-bit images.
    images = np.round(images * 255.0).astype(np.float32) / 255.0
    if method.kind in _2D_KINDS:  # I0's depth carried to the view, filled in its hole
      depths = None if carried is None else [
          depth_warp.fill_hole_depth(c.depth, c.hole) for c in carried]
    return images, holes, depths

  def run(self, pipeline_config, method: Method, scene: str, *, seed: int) -> dict:
    """Evaluates one method on one scene (skipped when its record exists)."""
    rec_path = record_path(self.workdir, method.name, scene)
    if os.path.isfile(rec_path):
      with open(rec_path, encoding="utf-8") as f:
        return json.load(f)
    run_dir = os.path.join(self.workdir, "runs", method.name, scene)  # pipeline kinds
    if self.paths:  # its runs are run_dir/{path}/
      record = path_protocol.evaluate(self, pipeline_config, method, scene, seed=seed)
      writers.save_json(rec_path, record)
      if method.kind == "pipeline" and not self.keep_runs and os.path.isdir(run_dir):
        _remove_run(run_dir)
      self.log(f"  {method.name:>22} scene {scene}: {record['timing_s']:.1f}s, PSNR "
               + path_protocol.summary(record, self.paths))
      return record
    t0 = time.perf_counter()
    cfg = self.scene_config(pipeline_config, method, scene)
    cams = self._cameras(cfg, scene)
    made = self.make(cfg, method, run_dir)
    images, holes, depths = self.images(cfg, method, scene, made, cams, cams,
                                         jax.random.PRNGKey(int(seed)))
    record = self._score(scene, images, holes, made.caption)
    if self.consistency is not None:
      record["consistency"] = self._consistency(method.kind, images, cams, holes, depths)
    self.describe(record, method, cfg, made)
    if made.done is not None:
      record["pipeline_timing_s"] = made.done.metrics["timing_s"]
    for a, image in zip(self.angles, images):
      writers.save_png(result_path(self.workdir, method.name, a, scene), image,
                       compress_level=RESULT_PNG_LEVEL)
    for name, extract in self.extractors.items():
      writers.save_npz(feature_path(self.workdir, name, method.name, scene),
                      features=extract(images), angles=np.asarray(self.angles))
    self._save_truth_features(scene)
    record["timing_s"] = round(time.perf_counter() - t0, 2)
    writers.save_json(rec_path, record)
    if method.kind == "pipeline" and not self.keep_runs:
      _remove_run(run_dir)
    self.log(f"  {method.name:>22} scene {scene}: {record['timing_s']:.1f}s, PSNR "
             + " ".join(_fmt_db(record["angles"][angle_key(a)]["psnr"]) for a in self.angles))
    return record

  def describe(self, record: dict, method: Method, cfg, made: _Made) -> None:
    """Adds the caption, the kind and the label to a record."""
    record.update(caption=made.caption, kind=method.kind, label=method_label(method, cfg))

  def consistency_of(self, kind, keys, images, cams, holes, depths) -> dict | None:
    """`view_consistency.view_consistency` of views in path order (a 2D `kind` through
    the exact homography where a pair shares a centre)."""
    return view_consistency.view_consistency(
        keys, images, cams, holes, depths=depths, homography_for_rotations=kind in _2D_KINDS,
        settings=self.consistency)

  def _consistency(self, kind, images, cams, holes, depths) -> dict | None:
    """`consistency_of` the views in ascending angle order."""
    order = sorted(range(len(self.angles)), key=lambda i: self.angles[i])
    pick = lambda xs: None if xs is None else [xs[i] for i in order]
    return self.consistency_of(kind, [angle_key(self.angles[i]) for i in order],
                               pick(list(images)), pick(cams), pick(holes), pick(depths))

  def _score(self, scene, images, holes, caption) -> dict:
    return {"angles": self.scores(self.truth(scene), [angle_key(a) for a in self.angles],
                                   images, holes, caption)}

  def scores(self, truth, keys, images, holes, caption) -> dict:
    """{key: {psnr, ssim, psnr_hole, hole_fraction, clip}} of `images` against `truth`
    (both [n, H, W, 3]); psnr_hole over R0's `holes`."""
    clip = None
    if self.clip is not None:
      from fd_jax.evaluation import features  # pylint: disable=g-import-not-at-top
      text = self.clip.text([caption])
      clip = features.clip_score(self.clip(images), np.repeat(text, len(images), 0))
    out = {}
    for i, k in enumerate(keys):
      hole = holes[i]
      out[k] = {
          "psnr": float(metrics.psnr(images[i], truth[i])),
          "ssim": float(metrics.ssim(images[i], truth[i])),
          "psnr_hole": float(metrics.psnr(images[i], truth[i], hole)) if hole.any() else None,
          "hole_fraction": float(hole.mean()),
          "clip": None if clip is None else float(clip[i]),
      }
    return out


def _remove_run(run_dir: str) -> None:
  """Removes a pipeline run's workdir, then runs/{m}/ and runs/ when left empty."""
  shutil.rmtree(run_dir)
  for folder in (os.path.dirname(run_dir), os.path.dirname(os.path.dirname(run_dir))):
    try:
      os.rmdir(folder)
    except OSError:  # not empty (another scene or method), or gone
      break


def _all_rotations(cams) -> bool:
  """Whether every camera shares the first one's centre (each pair is a pure rotation)."""
  return all(view_consistency.same_centre(cams[0], c) for c in cams[1:])


# -- the whole evaluation ---------------------------------------------------------------


def _extractors(metrics_cfg, log):
  """({name: FeatureExtractor}, CLIPEmbedder or None) from `config.metrics`."""
  from fd_jax.evaluation import features  # pylint: disable=g-import-not-at-top
  name = str(metrics_cfg.fid_extractor)
  extractors = {}
  if name == "auto":
    try:
      extractors["inception_fid"] = features.InceptionFID(device=metrics_cfg.device,
                                                          batch_size=metrics_cfg.batch_size)
    except UserError as e:
      log(f"note: no FID/KID ({e})")
  elif name == "inception_fid":
    extractors[name] = features.InceptionFID(device=metrics_cfg.device,
                                             batch_size=metrics_cfg.batch_size)
  elif name:
    raise UserError(f"unknown metrics.fid_extractor {name!r}; use inception_fid, auto or ''")
  clip = None
  if metrics_cfg.clip_model_path:
    clip = features.CLIPEmbedder(metrics_cfg.clip_model_path, device=metrics_cfg.device)
  return extractors, clip


def dataset_root(config, workdir: str, index: int = 0, num: int = 1) -> str:
  """`data.root`; for the synthetic suite, written there (default W/suite) if missing:
  the rooms of shard `index` of `num` only (those `select_scenes` then `shard` give it),
  so shards write the suite in parallel, each its own rooms (and the same captions)."""
  d = config.data
  if not d.synthetic:
    if not d.root:
      raise UserError("set --config.data.root=DIR (a folder in the Replica-20 layout)")
    return d.root
  root = d.root or os.path.join(workdir, "suite")
  seeds = synthetic_seeds(d)
  have = set(replica.scenes(root))
  mine = set(shard(_requested(d, [str(s) for s in seeds]), index, num))
  missing = [s for s in seeds if str(s) in mine and str(s) not in have]
  if missing:
    print(f"writing {len(missing)} synthetic scene(s) to {root} "
          f"({d.synthetic_width}x{d.synthetic_height})", flush=True)
    replica.write_synthetic_suite(root, seeds, width=int(d.synthetic_width),
                                  height=int(d.synthetic_height),
                                  supersample=int(d.synthetic_supersample), only=missing)
  return root


@dataclasses.dataclass(frozen=True)
class EvalJob:
  """What the (method, scene) units of one evaluation share. Picklable (it travels to Ray
  workers with every unit); `token` names the job, so that a process builds its
  `SceneEvaluator` (compiled renderers, feature extractors) once per job."""

  config: ml_collections.ConfigDict  # the whole evaluation config
  workdir: str
  root: str
  angles: tuple[float, ...]
  frame_size: tuple[int, int]  # (width, height) of the dataset's frames
  token: str
  paths: tuple = ()  # path_protocol.EvalPaths: the path protocol; empty: the yaw protocol


@dataclasses.dataclass(frozen=True)
class EvalUnit:
  """One method on one scene: the unit both executors schedule (`evaluate_unit`)."""

  job: EvalJob
  method: Method
  scene: str

  def __str__(self) -> str:
    return f"{self.method.name} on scene {self.scene}"


# This process's evaluator of the current job (`EvalJob.token` -> SceneEvaluator): the
# driver's for the local executor, a Ray worker's own for the units it runs.
_EVALUATORS: dict[str, SceneEvaluator] = {}


def _evaluator(job: EvalJob, log=lambda line: None) -> SceneEvaluator:
  if job.token not in _EVALUATORS:
    extractors, clip = _extractors(job.config.metrics, log)
    settings = view_consistency.settings_from_config(job.config.consistency,
                                                     frame_size=job.frame_size)
    _EVALUATORS.clear()
    _EVALUATORS[job.token] = SceneEvaluator(job.root, job.workdir, job.angles,
                                            paths=job.paths, extractors=extractors, clip=clip,
                                            consistency=settings,
                                            keep_runs=bool(job.config.eval.keep_runs))
  return _EVALUATORS[job.token]


def evaluate_unit(unit: EvalUnit) -> tuple[dict, list[str]]:
  """Evaluates one method on one scene (`SceneEvaluator.run`; skipped when its record
  exists): the task body of both executors. Returns (record, the lines it logged)."""
  evaluator = _evaluator(unit.job)
  lines = []
  evaluator.log = lines.append
  record = evaluator.run(unit.job.config.pipeline, unit.method, unit.scene,
                         seed=int(unit.job.config.seed))
  return record, lines


def run(config, workdir: str) -> dict | None:
  """Evaluates `config.methods` on this shard's scenes with `eval.executor` (local or
  ray, `fd_jax.executor`); returns the table (one shard) or None (several shards:
  assemble them with experiments/merge_results.py)."""
  paths = path_protocol.eval_paths(config.eval)  # empty: the yaw protocol
  angles = [] if paths else [float(a) for a in config.eval.angles]
  bad = [a for a in angles if a not in replica.ANGLES]
  if not paths and (bad or not angles):
    raise UserError(f"eval.angles {tuple(config.eval.angles)} must be a non-empty subset of "
                    f"the ground-truth angles {replica.ANGLES}")
  methods = methods_from_config(config)
  index, num = int(config.eval.shard_index), int(config.eval.num_shards)
  shard([], index, num)  # checks the indices before any work
  executor = executor_lib.settings_from_config(config.eval, "eval")
  if os.path.exists(workdir) and not os.path.isdir(workdir):
    raise UserError(f"workdir {workdir} exists and is not a folder")
  root = dataset_root(config, workdir, index, num)
  scenes = select_scenes(root, config.data)
  mine = shard(scenes, index, num)
  captioning = [apply_overrides(config.pipeline, m.overrides).caption for m in methods]
  needs_captions = any(c.backend == "mapping" and not c.mapping_file for c in captioning)
  size = check_dataset(root, mine, angles, captions=needs_captions)
  if paths:
    path_protocol.prepare_truth(config.data, root, mine, paths)
  view_consistency.settings_from_config(config.consistency, frame_size=size)  # checks
  log = ProgressLog(os.path.join(workdir, f"log.shard{index}-of-{num}.txt"))

  job = EvalJob(config, workdir, root, tuple(angles), tuple(size), uuid.uuid4().hex,
                tuple(paths))
  _evaluator(job, log)  # its feature extractors fail before anything is written
  workdir_lib.check_writable_folder(workdir)
  os.makedirs(workdir, exist_ok=True)
  writers.save_json(os.path.join(workdir, f"config.shard{index}-of-{num}.json"),
                   json.loads(config.to_json_best_effort()))
  # Every shard writes the same list: the merger checks that each scene has a record.
  writers.save_json(os.path.join(workdir, "scenes.json"), {"root": root, "scenes": scenes})
  views = (f"paths {', '.join(f'{p.name}={p.spec}' for p in paths)}" if paths else
           f"angles {', '.join(angle_key(a) for a in angles)}")
  log(f"evaluating {', '.join(m.name for m in methods)} on {len(mine)} of {len(scenes)} "
      f"scene(s) of {root} (shard {index}/{num}); {views}")
  units = [EvalUnit(job, m, s) for s in mine for m in methods]
  try:
    _run_units(units, executor, len(methods), len(mine), log)
    extractor = next(iter(_evaluator(job).extractors), None)
  finally:
    _EVALUATORS.pop(job.token, None)  # its renderers and images go with the run
  log.save("a")
  if num > 1:
    log(f"shard {index}/{num} done; when every shard is, run: python experiments/"
        f"merge_results.py --workdir {workdir} --config <the same config>")
    return None
  if paths:
    table = path_table.assemble(workdir, [m.name for m in methods], paths,
                                extractor=extractor)
    path_table.write_table(workdir, table, extractor=extractor)
    log(f"table: {os.path.join(workdir, 'table.md')}")
    return table
  table = eval_table.assemble(workdir, [m.name for m in methods], angles, extractor=extractor)
  eval_table.write_table(workdir, table, extractor=extractor)
  log(f"table: {os.path.join(workdir, 'table.md')}")
  return table


def _run_units(units, executor, num_methods: int, num_scenes: int, log) -> None:
  """Every unit through the executor; logs each unit's lines and "scene s done" once all
  methods of s have finished. On Ray, units that have a record are not submitted."""
  finished = {}

  def on_result(unit, result):
    for line in result[1]:
      log(line)
    finished[unit.scene] = finished.get(unit.scene, 0) + 1
    if finished[unit.scene] == num_methods:
      k = sum(n == num_methods for n in finished.values())
      log(f"scene {unit.scene} done ({k}/{num_scenes}; {log.eta(k, num_scenes)})")

  if executor.executor != "local":
    done = [os.path.isfile(record_path(u.job.workdir, u.method.name, u.scene)) for u in units]
    if any(done):
      log(f"{sum(done)} of {len(units)} (method, scene) unit(s) have records already")
    for u, d in zip(units, done):
      if d:
        on_result(u, ({}, []))
    units = [u for u, d in zip(units, done) if not d]
    log(f"submitting {len(units)} unit(s) to Ray")
  executor_lib.run_units(evaluate_unit, units, executor, on_result=on_result, log=log,
                         label=str)
