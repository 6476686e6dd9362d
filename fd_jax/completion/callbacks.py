"""The runner's built-in callbacks (`fd_jax.completion.events`): timing, outputs, the log.

  Timer           wall seconds per stage (metrics.json `timing_s`): the time from the
                  event that starts a stage to the event that ends it (`ENDS`), callbacks
                  excluded; `outputs` is the time `OutputWriter` spends writing (with
                  a background writer: preparing files, and waiting for it at the end).
  OutputWriter    the workdir's files (`fd_jax.completion.outputs`); on `Finished` the
                  final outputs and metrics.json, kept as `.metrics`. With
                  `output.background` the files are written by a
                  `fd_jax.data.background.BackgroundWriter` while the loop goes on;
                  `Finished` waits for every one (a writer's error is raised there, or at
                  the next event), so the run commits complete files only; `abort()`
                  (the runner's clean-up on failure) stops it.
  ProgressLogger  the progress lines (`fd_jax.progress.ProgressLog`), saved to log.txt on
                  `Finished`.

The runner calls them in the order Timer, OutputWriter, ProgressLogger (`built_in`), the
caller's callbacks, then `Timer.restart`, so a stage's time never includes a callback's.
"""

from __future__ import annotations

import contextlib
import time

import numpy as np

from fd_jax.completion import events as ev
from fd_jax.completion import hosts as hosts_lib
from fd_jax.completion import outputs
from fd_jax.data import background
from fd_jax.data import writers
from fd_jax.progress import ProgressLog
from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import native

__all__ = ["STAGES", "ENDS", "Timer", "timing_seconds", "OutputWriter", "ProgressLogger",
           "inside_fraction", "built_in"]

STAGES = ("input", "caption", "predict", "render", "inpaint", "merge", "optimise", "outputs")
ENDS = {ev.RunStarted: "input", ev.Captioned: "caption", ev.Predicted: "predict",
        ev.Covered: "render", ev.Observed: "render", ev.Completed: "inpaint",
        ev.Lifted: "merge", ev.Fitted: "optimise"}  # event -> the stage it ends


def timing_seconds(timing: dict) -> dict:
  """metrics.json's `timing_s`: every stage rounded to 10 ms, and their total."""
  out = {k: round(v, 2) for k, v in timing.items()}
  out["total"] = round(sum(timing.values()), 2)
  return out


class Timer:
  """`timing` {stage: seconds}, in `STAGES` order. Call it first and `restart` last on
  every event; `Message`s come from inside a stage and neither end nor start one."""

  def __init__(self):
    self.timing = dict.fromkeys(STAGES, 0.0)
    self._mark = time.perf_counter()

  def __call__(self, event) -> None:
    name = ENDS.get(type(event))
    if name:
      self.timing[name] += time.perf_counter() - self._mark

  def restart(self, event) -> None:
    if not isinstance(event, ev.Message):
      self._mark = time.perf_counter()


class OutputWriter:
  """Writes the run into `stage` (a `fd_jax.data.workdir.StagedWorkdir`); adds its own time to
  `timing["outputs"]`; `log` takes the final per-pose lines and notes."""

  def __init__(self, stage, config, renderer, log, timing: dict):
    self.stage, self.config, self.renderer, self.log, self.timing = (stage, config, renderer,
                                                                     log, timing)
    self.metrics = None
    self.files = background.BackgroundWriter(enabled=bool(config.output.background))

  def abort(self) -> None:
    """Stops the file writer (jobs not started are dropped); for the runner's clean-up."""
    self.files.abort()

  @contextlib.contextmanager
  def _timed(self):
    t = time.perf_counter()
    try:
      yield
    finally:
      self.timing["outputs"] += time.perf_counter() - t

  def __call__(self, event) -> None:
    self.files.check()  # a failed write stops the run at the next event
    if isinstance(event, ev.RunStarted):
      self.view, self.poses, self.eval_poses = event.view, event.poses, event.eval_poses
    elif isinstance(event, ev.Captioned):
      self.caption = event.caption
    elif isinstance(event, ev.Predicted):
      with self._timed():
        self.cameras = outputs.write_start(self.stage, self.config, self.view, event.scene,
                                           self.caption, submit=self.files.submit)
    elif isinstance(event, ev.Covered):
      self.initial_observed = event.observed
    elif isinstance(event, ev.StepFinished):
      with self._timed():
        outputs.write_step(self.stage, self.config, self.cameras, event.step, event.pose,
                           event.camera, event.observation, event.completed,
                           event.state.scene, submit=self.files.submit)
    elif isinstance(event, ev.Finished):
      with self._timed():
        result = outputs.write_final(self.stage, self.config, self.view, self.poses,
                                     self.eval_poses, event.state.scene, self.renderer,
                                     self.initial_observed, self.cameras, self.log,
                                     submit=self.files.submit)
        self.files.close()  # every file written (or the first error raised) before commit
      result["timing_s"] = timing_seconds(self.timing)
      result["rasterizer"] = native.describe()  # which path the renders ran (native / XLA)
      writers.save_json(self.stage.file("metrics.json"), result)
      self.metrics = result


class ProgressLogger:
  """The run's progress lines into `log` (a `ProgressLog`), saved on `Finished`."""

  def __init__(self, log: ProgressLog, config, timing: dict, workdir: str):
    self.log, self.config, self.timing, self.workdir = log, config, timing, workdir

  def __call__(self, event) -> None:
    log, c = self.log, self.config
    if isinstance(event, ev.RunStarted):
      self.view, self.total = event.view, len(event.poses)
      log(f"rasterizer: {native.summary()}")
      for kind in event.given:  # config.json names a backend the run did not use
        obj = getattr(event.hosts, {k: f for f, k in hosts_lib.KIND_OF.items()}[kind])
        log(f"note: {kind} is the given {type(obj).__name__}, not {kind}.backend="
            f"{c[kind].backend}")
    elif isinstance(event, ev.Captioned):
      cam = self.view.camera
      log(f"input {self.view.name} {cam.width}x{cam.height}; caption: {event.caption!r}")
      log(f"intrinsics from {self.view.intrinsics_source}: {self.view.intrinsics_detail}")
    elif isinstance(event, ev.Predicted):
      if self.view.depth is None and c.depth.input_backend == "auto":
        log(f"note: no depth for I0; every pose is a rotation about I0's camera centre, whose "
            f"image does not depend on depth (a homography), so a plane at "
            f"depth.constant={c.depth.constant:g} m is exact here")
      if not event.geometry and c.optimise.enabled:
        log("note: the optimisation fits colours and opacities only (optimise.geometry="
            f"{c.optimise.geometry}" + (": I0's depth is a plane, not a measurement)"
                                        if event.plane else ")"))
    elif isinstance(event, ev.Observed):
      obs, i = event.observation, event.step
      log(f"step {i}/{self.total} pose {event.pose.file_tag}: coverage "
          f"{100 * float(np.mean(obs.observed)):.1f}%, re-projected I0 into "
          f"{100 * float(np.mean(obs.reprojected)):.1f}% ({log.eta(i - 1, self.total)})")
      near = inside_fraction(obs, depth_m=float(c.schedule.inside_warning_depth_m))
      if near > float(c.schedule.inside_warning_fraction):
        log(f"warning: step {i} pose {event.pose.key}: the camera sits inside geometry "
            f"({100 * near:.0f}% of the view is rendered nearer than "
            f"{c.schedule.inside_warning_depth_m:g} m); move the path away from surfaces")
    elif isinstance(event, ev.Completed) and event.completed.depth_fit:
      s, b = event.completed.depth_fit
      log(f"    depth aligned: scale {s:.4f} shift {b:+.4f}")
    elif isinstance(event, ev.Lifted):
      log(f"    merged {event.added} new Gaussians -> {gs.num_valid(event.state.scene)} total")
    elif isinstance(event, ev.FitStarted) and event.step == 0:
      log(f"final optimisation over all {event.frames} frames")
    elif isinstance(event, ev.Message):
      log(event.text)
    elif isinstance(event, ev.Finished):
      log(f"done in {timing_seconds(self.timing)['total']:.1f}s; outputs in {self.workdir}")
      log.save()


def inside_fraction(obs, *, depth_m: float) -> float:
  """The share of the view's pixels covered by the scene nearer than `depth_m` metres
  (an `Observation`'s depth where observed): near 1 when the camera sits inside geometry."""
  return float(np.mean(np.asarray(obs.observed) & (np.asarray(obs.depth) < depth_m)))


def built_in(stage, config, renderer, timer: Timer) -> tuple[OutputWriter, tuple]:
  """A run's built-in callbacks into `stage`, in calling order (`timer` first; the
  runner calls `timer.restart` after the caller's), and the writer (its `.metrics`)."""
  log = ProgressLog(stage.file("log.txt"))
  writer = OutputWriter(stage, config, renderer, log, timer.timing)
  return writer, (timer, writer, ProgressLogger(log, config, timer.timing, stage.workdir))
