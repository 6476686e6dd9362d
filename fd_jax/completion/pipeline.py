"""The FlashDreamer runner: one image in, a completed Gaussian scene out.

Data flow (host stages at the edges, jitted stages in the middle; `fd_jax.completion.stages`):

  I0 --predictor--> R0 (world = I0's camera frame)          caption t0 = VLM(I0), once
  for each pose g_i of the schedule:
    observe(R_{i-1}, g_i)      render, coverage, hole mask, I0 re-projected      (jitted)
    complete_view(...)         inpaint the hole with t0, depth of the result     (host)
    lift(...)                  predictor -> hole pixels -> world -> scene slots  (jitted)
    fit(...)                   Adam, L1 over every frame so far                  (jitted)

`complete` checks the config (`validation`), takes the stages from `hosts` or the
registries (`hosts`), bounds the scene's capacity (`capacity`) and runs the loop, which
reports every stage output as an event (`events`) to the callbacks: timing, outputs and
the log (`callbacks`), then the caller's. Outputs go to a staging folder that replaces
the workdir on success (`fd_jax.data.workdir.StagedWorkdir`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fd_jax.completion import callbacks as callbacks_lib
from fd_jax.completion import capacity
from fd_jax.completion import events as ev
from fd_jax.completion import hosts as hosts_lib
from fd_jax.completion import masking
from fd_jax.completion import schedule as schedule_lib
from fd_jax.completion import stages
from fd_jax.completion import validation
from fd_jax.completion.hosts import Hosts
from fd_jax.completion.renderer import Renderer
from fd_jax.completion.stages import initial_scene, make_predictor
from fd_jax.completion.validation import validate_config
from fd_jax.data import inputs
from fd_jax.data import workdir as workdir_lib
from fd_jax.errors import UserError  # pylint: disable=unused-import  (as pipeline.UserError)
from fd_jax.splatting import gaussians as gs

__all__ = ["validate_config", "run", "complete", "Completion", "Hosts", "Renderer",
           "make_predictor", "initial_scene"]


@dataclasses.dataclass(frozen=True)
class Completion:
  """What `complete` returns: the metrics dict, the final scene (world = I0's camera
  frame), the input-only scene R0 it started from, the input view, the caption t0 and
  I0's depth [H, W] that R0 was placed on (`initial_scene`'s second value)."""

  metrics: dict
  scene: gs.GaussianScene
  initial_scene: gs.GaussianScene
  view: inputs.InputView
  caption: str
  initial_depth: np.ndarray | None = None


def run(config, workdir: str, *, overwrite: bool = False) -> dict:
  """Runs the whole job; returns the metrics dict. Raises UserError for bad input."""
  return complete(config, workdir, overwrite=overwrite).metrics


def complete(config, workdir: str, *, hosts: Hosts | None = None, callbacks=(),
             poses=None, renderer: Renderer | None = None,
             overwrite: bool = False) -> Completion:
  """Runs the whole job, writes the workdir, returns a `Completion`.

  `poses`: the `schedule.Pose`s to visit, in order, instead of `config.schedule`'s.

  `hosts`: stage objects to use instead of the config's registry names (`Hosts`; a field
  left None comes from the config). `callbacks`: callables `callback(event)` told every
  stage output (`fd_jax.completion.events`), after the built-in ones. `renderer`: a
  `Renderer` of the same render settings to reuse (its compiled functions carry over
  between runs, e.g. the scenes of an evaluation). `overwrite`: a non-empty workdir that
  holds no fd_jax run is moved aside on success instead of refused
  (`fd_jax.data.workdir.StagedWorkdir`).
  """
  validate_config(config, hosts)
  validation.check_callbacks(callbacks)
  timer = callbacks_lib.Timer()
  poses, eval_poses, view = schedule_lib.plan(
      config, poses, lambda eval_poses: inputs.load_input(config.input, eval_poses))
  validation.check_input_depth(config, view, eval_poses)
  given = hosts.given() if hosts is not None else ()
  hosts = hosts_lib.resolve(config, hosts)
  stage = workdir_lib.StagedWorkdir(workdir, overwrite=overwrite)
  writer = None
  try:
    renderer = renderer or Renderer(config)
    writer, built_in = callbacks_lib.built_in(stage, config, renderer, timer)
    chain = (*built_in, *callbacks, timer.restart)

    def emit(event):
      for callback in chain:
        callback(event)

    emit(ev.RunStarted(config, view, tuple(poses), tuple(eval_poses), hosts, given))
    state, scene0, depth0, caption = _loop(config, view, hosts, poses, eval_poses, renderer,
                                           emit)
    stage.commit()
    return Completion(writer.metrics, state.scene, scene0, view, caption, depth0)
  except BaseException:
    if writer is not None:
      writer.abort()  # its thread writes into the stage: stopped before the stage goes
    stage.discard()
    raise


def _loop(config, view, hosts: Hosts, poses, eval_poses, renderer, emit):
  """The algorithm: caption, R0, then observe / complete / lift / fit at every pose."""
  prompt = hosts.captioner(view.image, image_name=view.name)
  emit(ev.Captioned(prompt))
  scene0, depth0 = initial_scene(config, view, hosts.predictor, hosts.depth_estimator)
  plane = view.depth is None and config.depth.input_backend in ("auto", "constant")
  geometry = {"on": True, "off": False, "auto": not plane}[config.optimise.geometry]
  emit(ev.Predicted(scene0, depth0, plane, geometry))
  # Coverage of R0 at every pose (metrics' "before"); R0's holes bound what the schedule
  # can add, so the scene's capacity is fixed for the run and every stage compiles once.
  initial_observed = {p: masking.coverage_mask(renderer(scene0, p.camera(view.camera)).alpha,
                                               threshold=config.mask.alpha_threshold)
                      for p in eval_poses}
  emit(ev.Covered(initial_observed))
  state = stages.start(config, view, scene0, capacity=capacity.scene_bound(
      config, view.camera, poses, scene0, initial_observed, border=hosts.predictor.border))
  fit = lambda state, iters, key, **kw: stages.fit(
      config, renderer, state, iters=iters, key=key, n_slots=len(poses) + 1,
      geometry=geometry, log=lambda text: emit(ev.Message(text)), **kw)
  for i, pose in enumerate(poses, start=1):
    cam = pose.camera(view.camera)
    emit(ev.StepStarted(i, len(poses), pose, cam))
    obs = stages.observe(config, renderer, state.scene, cam, view, depth0)
    emit(ev.Observed(i, pose, obs))
    seed = stages.host_seed(stages.stream_key(state.key, stages.Stream.INPAINT, i))
    completed = stages.complete_view(config, hosts.inpainter, hosts.depth_estimator, obs,
                                     prompt=prompt, seed=seed)
    emit(ev.Completed(i, pose, completed, seed))
    state, added = stages.lift(state, hosts.predictor, completed, cam, obs.hole,
                               downsample=int(config.predictor.new_view_downsample))
    emit(ev.Lifted(i, pose, state, added))
    if config.optimise.enabled and config.optimise.iters > 0:
      emit(ev.FitStarted(i, len(state.frames), int(config.optimise.iters)))
      state = fit(state, int(config.optimise.iters),
                  stages.stream_key(state.key, stages.Stream.OPTIMISE, i),
                  newest=len(state.frames) - 1 if config.optimise.always_newest else -1)
      emit(ev.Fitted(i, state))
    emit(ev.StepFinished(i, pose, cam, obs, completed, state))
  if config.optimise.enabled and config.optimise.final_iters > 0:
    emit(ev.FitStarted(0, len(state.frames), int(config.optimise.final_iters)))
    state = fit(state, int(config.optimise.final_iters),
                stages.stream_key(state.key, stages.Stream.FINAL, 0),
                frames_per_iter=int(config.optimise.final_frames_per_iter))
    emit(ev.Fitted(0, state))
  emit(ev.Finished(state))
  return state, scene0, depth0, prompt
