"""The runner's events, observed through a callback: their order and contents, the
built-in callbacks' outputs beside them, and user callbacks running after the built-ins."""

import json
import os
import time

import pytest

import tiny_runs
from fd_jax.completion import callbacks, events, pipeline
from fd_jax.completion.schedule import Pose
from fd_jax.splatting import gaussians as gs


_config = tiny_runs.one_pose_config


class Recorder:
  """Keeps every event; sleeps on RunStarted (a callback's time must not count as a
  stage's)."""

  def __init__(self, sleep_s):
    self.events, self.sleep_s = [], sleep_s

  def __call__(self, event):
    self.events.append(event)
    if isinstance(event, events.RunStarted):
      time.sleep(self.sleep_s)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
  c = _config()
  recorder = Recorder(sleep_s=1.0)
  workdir = str(tmp_path_factory.mktemp("events") / "run")
  done = pipeline.complete(c, workdir, callbacks=[recorder])
  return c, done, recorder.events, workdir


@pytest.mark.slow
def test_events_come_in_the_documented_order(run):
  c, _, seen, _ = run
  names = [type(e).__name__ for e in seen]
  fit_lines = c.optimise.iters // c.optimise.log_every + (c.optimise.iters % c.optimise.log_every
                                                          > 0)
  assert names == (["RunStarted", "Captioned", "Predicted", "Covered", "StepStarted",
                    "Observed", "Completed", "Lifted", "FitStarted"] + ["Message"] * fit_lines
                   + ["Fitted", "StepFinished", "FitStarted"]
                   + ["Message"] * (c.optimise.final_iters // c.optimise.log_every
                                    + (c.optimise.final_iters % c.optimise.log_every > 0))
                   + ["Fitted", "Finished"]), names
  assert [(e.step, e.iters) for e in seen if isinstance(e, events.FitStarted)] == [
      (1, c.optimise.iters), (0, c.optimise.final_iters)]


@pytest.mark.slow
def test_events_carry_the_stage_outputs(run):
  c, done, seen, workdir = run
  by_type = {}
  for e in seen:
    by_type.setdefault(type(e), []).append(e)
  (predicted,), (lifted,), (step,) = (by_type[events.Predicted], by_type[events.Lifted],
                                      by_type[events.StepFinished])
  assert predicted.scene is done.initial_scene and by_type[events.Captioned][0].caption == (
      done.caption)
  assert lifted.added == gs.num_valid(lifted.state.scene) - gs.num_valid(done.initial_scene) > 0
  assert step.pose.yaw_deg == 10.0 and step.camera.width == 64
  assert step.observation is by_type[events.Observed][0].observation
  assert step.completed is by_type[events.Completed][0].completed
  assert step.state is by_type[events.Fitted][0].state and len(step.state.frames) == 2
  assert by_type[events.Finished][0].state.scene is done.scene
  assert set(by_type[events.Covered][0].observed) == {step.pose, Pose.yaw(0.0)}  # eval poses
  # The Message events are the log's optimisation lines, word for word.
  log = open(os.path.join(workdir, "log.txt"), encoding="utf-8").read().splitlines()
  lines = [line.split("] ", 1)[1] for line in log]
  assert [e.text for e in by_type[events.Message]] == [x for x in lines if "optimise " in x]
  assert lines[-1].startswith("done in ") and "final optimisation over all 2 frames" in lines


@pytest.mark.slow
def test_timing_excludes_callbacks_and_keeps_its_keys(run):
  _, done, _, workdir = run
  metrics = json.load(open(os.path.join(workdir, "metrics.json"), encoding="utf-8"))
  assert metrics == json.loads(json.dumps(done.metrics))
  timing = metrics["timing_s"]
  assert list(timing) == list(callbacks.STAGES) + ["total"]
  assert timing["caption"] < 0.5  # the recorder slept 1 s between input and caption
  assert timing["total"] == pytest.approx(sum(v for k, v in timing.items() if k != "total"),
                                          abs=0.06)
  # Rounded to 10 ms: with the compilation cache warm, most stages of this one-pose 64x36
  # run take a few ms and may read 0; none is negative, and the run took time.
  assert all(v >= 0 for v in timing.values()), timing
  assert timing["total"] > 0, timing


def test_a_raising_callback_stops_the_run_and_writes_nothing(tmp_path):
  def fail_after_the_caption(event):
    if isinstance(event, events.Captioned):
      raise RuntimeError("stop here")

  with pytest.raises(RuntimeError, match="stop here"):
    pipeline.complete(_config(), str(tmp_path / "run"), callbacks=[fail_after_the_caption])
  assert os.listdir(tmp_path) == []  # neither the workdir nor a staging folder


def test_events_are_frozen():
  e = events.Captioned("a room")
  with pytest.raises(AttributeError):
    e.caption = "a kitchen"


def test_callbacks_that_cannot_be_called_are_refused_before_any_work(tmp_path):
  with pytest.raises(pipeline.UserError, match=r"callbacks=\[f\], not f"):
    pipeline.complete(_config(), str(tmp_path / "run"), callbacks=print)
  with pytest.raises(pipeline.UserError, match="callbacks holds a int, which is not callable"):
    pipeline.complete(_config(), str(tmp_path / "run"), callbacks=[print, 3])
  assert os.listdir(tmp_path) == []
