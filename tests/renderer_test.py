"""`Renderer(remember=True)`: renders of a live scene at a camera it was rendered at come
back without rendering, bit for bit the fresh render, read-only, and go with their scene;
a pipeline run's renders at its evaluation poses serve the evaluation's scoring."""

import gc

import numpy as np
import pytest

from fd_jax.completion import pipeline, schedule, stages
from fd_jax.completion.renderer import Renderer
from fd_jax.completion.schedule import Pose
from fd_jax.data import inputs

import tiny_runs


def _fields(out):
  return {k: np.asarray(getattr(out, k)) for k in ("rgb", "alpha", "depth")}


@pytest.fixture(scope="module")
def r0():
  c = tiny_runs.one_pose_config()
  view = inputs.load_input(c.input, [])
  return c, view, stages.initial_scene(c, view, stages.make_predictor(c))[0]


def test_a_remembered_render_is_the_fresh_one_and_goes_with_its_scene(r0):
  c, view, scene = r0
  cams = [Pose.yaw(a).camera(view.camera) for a in (-20.0, 20.0)]
  memo, plain = Renderer(c, remember=True), Renderer(c)
  first = memo(scene, cams[0])
  assert memo(scene, cams[0]) is first and memo.memo_hits == 1
  for k, v in _fields(first).items():
    np.testing.assert_array_equal(v, _fields(plain(scene, cams[0]))[k], err_msg=k)
    assert not v.flags.writeable, k  # shared by every caller: nobody may write into it
  other = memo(scene, cams[1])  # another camera: rendered
  assert memo.memo_hits == 1 and not np.array_equal(other.rgb, first.rgb)
  assert plain(scene, cams[0]) is not plain(scene, cams[0])  # off by default
  copy = type(scene)(**{f: getattr(scene, f) for f in scene.__dataclass_fields__})
  memo(copy, cams[0])  # an equal scene that is another object: rendered
  assert memo.memo_hits == 1
  del copy
  gc.collect()
  memo(scene, cams[1])
  assert len(memo._memo) == 2 and memo.memo_hits == 2  # pylint: disable=protected-access
  memo.forget()
  assert not memo._memo  # pylint: disable=protected-access


def test_a_runs_renders_at_its_evaluation_poses_are_remembered(r0, tmp_path):
  # What the evaluation renders after a pipeline run at full size (R0's coverage and the
  # final views at the evaluation poses) the run has rendered already.
  c, view, _ = r0
  memo = Renderer(c, remember=True)
  done = pipeline.complete(c, str(tmp_path / "run"), renderer=memo)
  _, eval_poses, _ = schedule.plan(c, None, lambda poses: inputs.load_input(c.input, poses))
  assert len(eval_poses) >= 2
  before = memo.memo_hits
  for pose in eval_poses:
    cam = pose.camera(done.view.camera)
    for scene in (done.initial_scene, done.scene):
      out = memo(scene, cam)
      np.testing.assert_array_equal(out.rgb, Renderer(c)(scene, cam).rgb)
  assert memo.memo_hits - before == 2 * len(eval_poses)
