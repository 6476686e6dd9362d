"""The loop along a camera path (`schedule.path`): translated poses, and the warning for a
camera inside geometry."""

import types

import numpy as np
import pytest

from configs import default
from fd_jax.completion import callbacks, events, pipeline, schedule
from fd_jax.completion import stages
from fd_jax.progress import ProgressLog

PATH = "backward:0.2:1,right:0.1:1"  # two translated steps: parallax, disocclusions


@pytest.fixture(scope="module")
def path_run(tmp_path_factory):
  """The smoke room (it has a true depth) along PATH, in-process."""
  config = default.get_config("smoke")
  config.schedule.path = PATH
  config.output.turntable = False
  seen, workdir = [], tmp_path_factory.mktemp("path") / "run"
  done = pipeline.complete(config, str(workdir), callbacks=[seen.append])
  return config, done, seen, workdir


@pytest.mark.slow
def test_the_loop_visits_every_step_of_the_path_and_fills_it(path_run):
  config, done, seen, workdir = path_run
  poses = schedule.poses_from_config(config.schedule)
  assert [e.pose for e in seen if isinstance(e, events.StepStarted)] == poses
  assert all(not p.is_pure_rotation for p in poses)
  for p in poses:
    entry = done.metrics["angles"][p.key]
    assert entry["coverage_before"] < 0.999  # moving shows what R0 lacks ...
    assert entry["coverage_after"] == pytest.approx(1.0, abs=2e-3)  # ... and the loop fills it
  added = [e.added for e in seen if isinstance(e, events.Lifted)]
  assert len(added) == 2 and all(a > 0 for a in added)
  assert (workdir / "path.mp4").is_file()  # output.path_video=auto: a camera path has one
  from fd_jax.data import trajectory  # pylint: disable=g-import-not-at-top
  replay = trajectory.read_transforms(str(workdir / "transforms.json"))  # I0, then the steps
  assert len(replay) == 3
  np.testing.assert_allclose(replay[2].c2w, poses[1].matrix, atol=1e-5)
  config.schedule.path, config.schedule.trajectory = "", str(workdir / "transforms.json")
  again = schedule.poses_from_config(config.schedule)  # the run replayed: I0 is not a step
  assert [p.key for p in again] == [p.key for p in poses]
  log = (workdir / "log.txt").read_text()
  assert "warning" not in log and f"step 2/2 pose {poses[1].file_tag}" in log


def _observation(depth, observed):
  h, w = depth.shape
  zeros = np.zeros((h, w, 3), np.float32)
  return stages.Observation(rgb=zeros, alpha=observed.astype(np.float32), depth=depth,
                            observed=observed, hole=~observed, guided=zeros, guide=zeros,
                            reprojected=np.zeros((h, w), bool))


def test_inside_fraction_counts_covered_pixels_nearer_than_the_limit():
  depth = np.full((4, 5), 2.0, np.float32)
  depth[:3, :4] = 0.01
  observed = np.ones((4, 5), bool)
  observed[0] = False  # an uncovered pixel is never "inside"
  obs = _observation(depth, observed)
  assert callbacks.inside_fraction(obs, depth_m=0.05) == pytest.approx(8 / 20)
  assert callbacks.inside_fraction(obs, depth_m=0.001) == 0.0


def test_a_camera_inside_geometry_is_a_warning_naming_the_step(tmp_path):
  config = default.get_config("smoke")
  log = ProgressLog(str(tmp_path / "log.txt"))
  logger = callbacks.ProgressLogger(log, config, {}, str(tmp_path))
  logger.view, logger.total = types.SimpleNamespace(depth=None), 3
  pose = schedule.Pose.yaw(0.0).backward(-2.5)  # 2.5 m forward: through the wall
  near = _observation(np.full((6, 8), 0.02, np.float32), np.ones((6, 8), bool))
  logger(events.Observed(2, pose, near))
  far = _observation(np.full((6, 8), 3.0, np.float32), np.ones((6, 8), bool))
  logger(events.Observed(3, pose, far))
  log.save()
  text = (tmp_path / "log.txt").read_text()
  assert f"warning: step 2 pose {pose.key}: the camera sits inside geometry (100% of the view" \
         in text
  assert "warning: step 3" not in text
