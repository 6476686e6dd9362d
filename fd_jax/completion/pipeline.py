"""The FlashDreamer runner: one image in, a completed Gaussian scene out.

Data flow (host stages at the edges, jitted stages in the middle; `fd_jax.completion.stages`):

  I0 --predictor--> R0 (world = I0's camera frame)          caption t0 = VLM(I0), once
  for each pose g_i of the schedule:
    observe(R_{i-1}, g_i)      render, coverage, hole mask, I0 re-projected      (jitted)
    complete_view(...)         inpaint the hole with t0, depth of the result     (host)
    lift(...)                  predictor -> hole pixels -> world -> scene slots  (jitted)
    fit(...)                   Adam, L1 over every frame so far                  (jitted)
  outputs: PLY, npz, views, contact sheet, turntable, metrics (`outputs`)

Everything is written to a staging folder that replaces the workdir on success
(`fd_jax.data.workdir.StagedWorkdir`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import time

import numpy as np

from fd_jax import backends
from fd_jax.completion import masking
from fd_jax.completion import outputs
from fd_jax.completion import reproject
from fd_jax.completion import schedule as schedule_lib
from fd_jax.completion import stages
from fd_jax.completion.predictor import GaussianPredictor
from fd_jax.completion.renderer import Renderer
from fd_jax.completion.stages import initial_scene, make_predictor
from fd_jax.data import inputs
from fd_jax.data import workdir as workdir_lib
from fd_jax.data import writers
from fd_jax.errors import UserError
from fd_jax.progress import ProgressLog
from fd_jax.splatting import gaussians as gs

__all__ = ["validate_config", "run", "complete", "Completion", "Renderer", "make_predictor",
           "initial_scene"]


def validate_config(config) -> None:
  """Checks everything that can be checked before any work or output."""
  schedule_lib.poses_from_config(config.schedule)
  for registry, kind, name in (
      (backends.CAPTIONERS, "caption", config.caption.backend),
      (backends.INPAINTERS, "inpaint", config.inpaint.backend),
      (backends.DEPTH_ESTIMATORS, "depth", config.depth.backend),
      (stages.PREDICTORS, "predictor", config.predictor.backend)):
    backends.check_backend_name(registry, kind, name)
  if config.optimise.geometry not in ("auto", "on", "off"):
    raise UserError(f"optimise.geometry {config.optimise.geometry!r} is unknown; use auto, on "
                    "or off")
  if config.depth.input_backend not in ("auto", "constant", "model"):
    raise UserError(f"depth.input_backend {config.depth.input_backend!r} is unknown; use auto, "
                    "constant or model")
  if config.depth.input_backend == "model" and config.depth.backend == "rendered":
    raise UserError("depth.input_backend=model estimates I0's depth with depth.backend, which "
                    "is 'rendered' (it needs a scene); set e.g. "
                    "--config.depth.backend=transformers_depth")
  if not float(config.output.eval_backward) >= 0:
    raise UserError(f"output.eval_backward must be >= 0 metres, got {config.output.eval_backward}")
  if config.output.turntable_format not in ("mp4", "gif"):
    raise UserError(f"output.turntable_format {config.output.turntable_format!r} is unknown; "
                    "use mp4 or gif")
  inputs.check_working_size(config.input)
  for name, value, low in (
      ("predictor.new_view_downsample", config.predictor.new_view_downsample, 1),
      ("optimise.crop_pixels", config.optimise.crop_pixels, 0)):
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
      raise UserError(f"{name}={value!r} must be an integer of at least {low}")


@dataclasses.dataclass(frozen=True)
class Completion:
  """What `complete` returns: the metrics dict, the final scene (world = I0's camera
  frame), the input-only scene R0 it started from, the input view and the caption t0."""

  metrics: dict
  scene: gs.GaussianScene
  initial_scene: gs.GaussianScene
  view: inputs.InputView
  caption: str


def run(config, workdir: str, *, overwrite: bool = False) -> dict:
  """Runs the whole job; returns the metrics dict. Raises UserError for bad input."""
  return complete(config, workdir, overwrite=overwrite).metrics


def complete(config, workdir: str, *, renderer: Renderer | None = None,
             overwrite: bool = False) -> Completion:
  """Runs the whole job, writes the workdir, returns a `Completion`.

  `renderer`: a `Renderer` of the same render settings to reuse (its compiled
  functions carry over between runs, e.g. the scenes of an evaluation). `overwrite`: a
  non-empty workdir that holds no fd_jax run is moved aside on success instead of
  refused (`fd_jax.data.workdir.StagedWorkdir`).
  """
  validate_config(config)
  poses = schedule_lib.poses_from_config(config.schedule)
  eval_poses = schedule_lib.evaluation_poses(poses,
                                             backward_m=float(config.output.eval_backward))
  t = time.perf_counter()
  view = inputs.load_input(config.input, eval_poses)
  if view.depth is None and config.depth.input_backend == "auto" and any(
      p.backward_m for p in eval_poses):
    raise UserError("no depth for the input image, and a pose translates the camera (where "
                    "depth matters): pass --config.input.depth=FILE, "
                    "--config.depth.input_backend=constant, or =model with a learned "
                    "depth.backend")
  make = lambda registry, kind: backends.make_backend(registry, kind,
                                                      config[kind].backend, config)
  hosts = _Hosts(captioner=make(backends.CAPTIONERS, "caption"),
                 inpainter=make(backends.INPAINTERS, "inpaint"),
                 depth=make(backends.DEPTH_ESTIMATORS, "depth"), predict=make_predictor(config))
  timing = {"input": time.perf_counter() - t}
  stage = workdir_lib.StagedWorkdir(workdir, overwrite=overwrite)
  try:
    done = _loop(config, view, hosts, poses=poses, eval_poses=eval_poses, stage=stage,
                 renderer=renderer or Renderer(config), timing=timing)
    stage.commit()
    return done
  except BaseException:
    stage.discard()
    raise


@contextlib.contextmanager
def _timed(timing: dict, name: str):
  """Adds the block's wall time to `timing[name]`."""
  t = time.perf_counter()
  try:
    yield
  finally:
    timing[name] = timing.get(name, 0.0) + time.perf_counter() - t


def _hole_bound(config, cam0, poses, initial_observed) -> list[int]:
  """Upper bounds of the pixels (or, lifted in d x d blocks, the blocks) each pose of the
  schedule will lift.

  R0's hole at a pose bounds it, but counts again what earlier poses fill. For a pose
  that is a pure rotation, only rays no earlier frame saw (I0 or an earlier pure-rotation
  pose, whose lifted pixels cover their whole view) can be holes: that count, grown by
  the mask dilation plus 2 px for partially covered seams, and by a quarter, is used
  when smaller. A d x d block holding a hole pixel lies within d - 1 px of it, so the
  blocks are at most the hole grown by d - 1 px, over d^2. A bound that is too small is
  never wrong, only slower: `stages.lift` grows the scene (and the stages compile again)
  when the new Gaussians do not fit.
  """
  d = int(config.predictor.new_view_downsample)
  seen, out = [cam0], []
  for pose in poses:
    cam = pose.camera(cam0)
    hole = np.asarray(masking.dilate(~initial_observed[pose], pixels=d - 1))
    count = int(hole.sum())
    if not pose.backward_m:
      unseen = reproject.unseen_by(seen, cam)
      grown = masking.dilate(unseen, pixels=int(config.mask.dilate_px) + 2 + d - 1)
      count = min(count, int(1.25 * np.asarray(grown).sum()))
      seen.append(cam)
    out.append(-(-count // (d * d)))
  return out


@dataclasses.dataclass(frozen=True)
class _Hosts:
  """The run's host-side stages (`fd_jax.backends` protocols) and its predictor."""

  captioner: backends.Captioner
  inpainter: backends.Inpainter
  depth: backends.DepthEstimator
  predict: GaussianPredictor


def _loop(config, view, hosts: _Hosts, *, poses, eval_poses, stage, renderer,
          timing) -> Completion:
  log, timed = ProgressLog(stage.file("log.txt")), functools.partial(_timed, timing)
  for name in ("caption", "predict", "render", "inpaint", "merge", "optimise", "outputs"):
    timing.setdefault(name, 0.0)
  with timed("caption"):
    prompt = hosts.captioner(view.image, image_name=view.name)
  log(f"input {view.name} {view.camera.width}x{view.camera.height}; caption: {prompt!r}")
  with timed("predict"):
    scene0, depth0 = initial_scene(config, view, hosts.predict, hosts.depth)
  if view.depth is None and config.depth.input_backend == "auto":
    log(f"note: no depth for I0; every pose is a rotation about I0's camera centre, whose "
        f"image does not depend on depth (a homography), so a plane at "
        f"depth.constant={config.depth.constant:g} m is exact here")
  plane = view.depth is None and config.depth.input_backend in ("auto", "constant")
  geometry = {"on": True, "off": False, "auto": not plane}[config.optimise.geometry]
  if not geometry and config.optimise.enabled:
    log("note: the optimisation fits colours and opacities only (optimise.geometry="
        f"{config.optimise.geometry}" + (": I0's depth is a plane, not a measurement)"
                                         if plane else ")"))
  with timed("outputs"):
    cameras = outputs.write_start(stage, config, view, scene0, prompt)
  # Coverage of R0 at every pose (metrics' "before"); R0's holes bound what the schedule
  # can add, so the scene's capacity is fixed for the run and every stage compiles once.
  with timed("render"):
    initial_observed = {p: masking.coverage_mask(renderer(scene0, p.camera(view.camera)).alpha,
                                                 threshold=config.mask.alpha_threshold)
                        for p in eval_poses}
  b = int(hosts.predict.border)  # R0 keeps a predictor's border band: layers x (H+2b) x (W+2b)
  per_pixel = scene0.capacity // ((view.camera.width + 2 * b) * (view.camera.height + 2 * b))
  bound = gs.num_valid(scene0) + per_pixel * sum(
      _hole_bound(config, view.camera, poses, initial_observed))
  state = stages.start(config, view, scene0, capacity=bound)
  optimising = config.optimise.enabled and config.optimise.iters > 0
  for i, pose in enumerate(poses, start=1):
    cam = pose.camera(view.camera)
    with timed("render"):
      obs = stages.observe(config, renderer, state.scene, cam, view, depth0)
    log(f"step {i}/{len(poses)} pose {pose.file_tag}: coverage "
        f"{100 * float(np.mean(obs.observed)):.1f}%, re-projected I0 into "
        f"{100 * float(np.mean(obs.reprojected)):.1f}% ({log.eta(i - 1, len(poses))})")
    with timed("inpaint"):  # inpainting and the depth of the completed view
      seed = stages.host_seed(stages.stream_key(state.key, stages.Stream.INPAINT, i))
      completed = stages.complete_view(config, hosts.inpainter, hosts.depth, obs, prompt=prompt,
                                       seed=seed)
    if completed.depth_fit:
      log(f"    depth aligned: scale {completed.depth_fit[0]:.4f} "
          f"shift {completed.depth_fit[1]:+.4f}")
    with timed("merge"):
      state, added = stages.lift(state, hosts.predict, completed, cam, obs.hole,
                                 downsample=int(config.predictor.new_view_downsample))
    log(f"    merged {added} new Gaussians -> {gs.num_valid(state.scene)} total")
    if optimising:
      with timed("optimise"):
        state = stages.fit(config, renderer, state, iters=int(config.optimise.iters),
                           key=stages.stream_key(state.key, stages.Stream.OPTIMISE, i),
                           n_slots=len(poses) + 1, log=log, geometry=geometry,
                           newest=len(state.frames) - 1 if config.optimise.always_newest else -1)
    with timed("outputs"):
      outputs.write_step(stage, cameras, i, pose, cam, obs, completed, state.scene)
  if config.optimise.enabled and config.optimise.final_iters > 0:
    log(f"final optimisation over all {len(state.frames)} frames")
    with timed("optimise"):
      state = stages.fit(config, renderer, state, iters=int(config.optimise.final_iters),
                         key=stages.stream_key(state.key, stages.Stream.FINAL, 0),
                         n_slots=len(poses) + 1, log=log, geometry=geometry,
                         frames_per_iter=int(config.optimise.final_frames_per_iter))
  with timed("outputs"):
    result = outputs.write_final(stage, config, view, poses, eval_poses, state.scene, renderer,
                                 initial_observed, cameras, log)
  result["timing_s"] = {k: round(v, 2) for k, v in timing.items()}
  result["timing_s"]["total"] = round(sum(timing.values()), 2)
  writers.save_json(stage.file("metrics.json"), result)
  log(f"done in {result['timing_s']['total']:.1f}s; outputs in {stage.workdir}")
  log.save()
  return Completion(result, state.scene, scene0, view, prompt)
