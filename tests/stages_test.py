"""The runner's stages called in-process on one pose, compilation counts over a 3-pose run,
and bit-identical runs for one seed."""

import dataclasses
import json
import os

import jax
import numpy as np
import pytest
from jax._src import dispatch

from configs import default
from fd_jax import backends
from fd_jax.completion import events, pipeline, stages
from fd_jax.completion.renderer import Renderer
from fd_jax.completion.schedule import Pose
from fd_jax.data import inputs
from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import rasterizer


def _config(**schedule):
  c = default.get_config("smoke")
  c.input.width, c.input.height = 64, 36
  c.output.turntable = False
  for k, v in schedule.items():
    c.schedule[k] = v
  return c


def test_each_stage_on_one_pose():
  c = _config()
  view = inputs.load_input(c.input, [])
  predict = stages.make_predictor(c)
  scene0, depth0 = stages.initial_scene(c, view, predict)
  renderer = Renderer(c)
  state = stages.start(c, view, scene0, capacity=2 * scene0.capacity)
  assert gs.num_valid(state.scene) == gs.num_valid(scene0) and len(state.frames) == 1
  assert state.scene.capacity >= 2 * scene0.capacity

  cam = Pose.yaw(20.0).camera(view.camera)
  obs = stages.observe(c, renderer, state.scene, cam, view, depth0)
  h, w = 36, 64
  assert obs.rgb.shape == (h, w, 3) and obs.hole.shape == (h, w) and obs.hole.dtype == bool
  assert np.array_equal(obs.observed, obs.alpha > c.mask.alpha_threshold)
  assert (obs.hole | obs.observed).all() and obs.hole[:, -1].all()  # new content on the right
  assert obs.hole.sum() > (~obs.observed).sum()  # dilated
  assert not (obs.reprojected & ~obs.observed).any() and obs.reprojected.mean() > 0.3
  np.testing.assert_array_equal(obs.guided[obs.reprojected], obs.guide[obs.reprojected])

  inpainter = backends.make_backend(backends.INPAINTERS, "inpaint", c.inpaint.backend, c)
  depth_backend = backends.make_backend(backends.DEPTH_ESTIMATORS, "depth", c.depth.backend, c)
  done = stages.complete_view(c, inpainter, depth_backend, obs, prompt="a room", seed=3)
  assert done.image.shape == (h, w, 3) and done.image.dtype == np.float32
  np.testing.assert_array_equal(done.image[obs.reprojected], obs.guide[obs.reprojected])
  assert done.depth.shape == (h, w) and (done.depth > 0).all()
  assert done.depth_fit is not None  # depth.align is on

  lifted, added = stages.lift(state, predict, done, cam, obs.hole)
  assert added == 2 * int(obs.hole.sum())  # the geometric predictor's two per hole pixel
  ys, xs = np.nonzero(obs.hole)
  assert lifted.frames[1].focus == pytest.approx((xs.mean() + 0.5, ys.mean() + 0.5))
  # Lifted in 2x2 blocks: a block is kept when any of its pixels is a hole.
  coarse, added2 = stages.lift(state, predict, done, cam, obs.hole, downsample=2)
  blocks = obs.hole.reshape(h // 2, 2, w // 2, 2).any(axis=(1, 3))
  assert added2 == 2 * int(blocks.sum()) == gs.num_valid(coarse.scene) - gs.num_valid(state.scene)
  assert coarse.frames[1].image is done.image  # the frame keeps the full resolution
  assert gs.num_valid(lifted.scene) == gs.num_valid(state.scene) + added
  assert lifted.scene.capacity == state.scene.capacity  # written into free slots
  assert len(lifted.frames) == 2 and lifted.frames[1].camera is cam

  def loss(scene):
    return np.mean([np.abs(renderer(scene, f.camera).rgb - f.image).mean()
                    for f in lifted.frames])

  fitted = stages.fit(c, renderer, lifted, iters=8, key=jax.random.PRNGKey(0), n_slots=3,
                      frames_per_iter=0)
  assert loss(fitted.scene) < loss(lifted.scene)
  assert len(fitted.frames) == 2


def test_streams_are_distinct_per_stage_and_step():
  root = jax.random.PRNGKey(0)
  keys = {(s, i): tuple(np.asarray(jax.random.key_data(stages.stream_key(root, s, i))).ravel())
          for s in stages.Stream for i in range(1200)}
  assert len(set(keys.values())) == len(keys)
  assert 0 <= stages.host_seed(stages.stream_key(root, stages.Stream.INPAINT, 1)) < 2**31


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
  """The smoke config with three poses, run twice in one process; compile counts of the
  first run at the end of each step."""
  compiles = [0]

  def listen(event, duration, **kw):
    del duration, kw
    compiles[0] += event == dispatch.BACKEND_COMPILE_EVENT

  jax.monitoring.register_event_duration_secs_listener(listen)
  at_step = []

  def count_at_step_end(event):  # a callback: runs after the step's outputs are written
    if isinstance(event, events.StepFinished):
      at_step.append(compiles[0])

  c = default.get_config("smoke")
  c.schedule.angles = (10.0, -10.0, 20.0)
  c.output.turntable = False
  dirs = [str(tmp_path_factory.mktemp(f"run{i}")) for i in range(2)]
  first = pipeline.complete(c, dirs[0], callbacks=[count_at_step_end])
  second = pipeline.complete(c, dirs[1])
  return first, second, dirs, at_step


@pytest.mark.slow
def test_no_compilation_after_the_first_pose(two_runs):
  _, _, _, at_step = two_runs
  assert len(at_step) == 3
  assert at_step[0] > 0 and at_step[1] == at_step[0] and at_step[2] == at_step[0], at_step


@pytest.mark.slow
def test_same_seed_gives_bit_identical_outputs(two_runs):
  first, second, dirs, _ = two_runs
  for a, b in zip(jax.tree_util.tree_leaves(first.scene), jax.tree_util.tree_leaves(second.scene)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  for name in ("scene.ply", "cameras.json"):  # the final scene; each step's count of it
    with open(os.path.join(dirs[0], name), "rb") as x, open(os.path.join(dirs[1], name),
                                                            "rb") as y:
      assert x.read() == y.read(), name
  for sub in ("views", "steps"):
    for f in sorted(os.listdir(os.path.join(dirs[0], sub))):
      with open(os.path.join(dirs[0], sub, f), "rb") as x, open(os.path.join(dirs[1], sub, f),
                                                                "rb") as y:
        assert x.read() == y.read(), f
  m = [json.load(open(os.path.join(d, "metrics.json"), encoding="utf-8")) for d in dirs]
  assert m[0]["angles"] == m[1]["angles"] and first.caption == second.caption


@pytest.mark.slow
def test_run_outputs_describe_every_frame(two_runs):
  first, _, dirs, _ = two_runs
  cams = json.load(open(os.path.join(dirs[0], "cameras.json"), encoding="utf-8"))
  assert [f["tag"] for f in cams["frames"]] == ["input", "+10", "-10", "+20"]
  assert cams["caption"] == first.caption
  for f in cams["frames"]:
    for key in ("image", "render", "mask", "inpainted", "scene"):
      if key in f:
        assert os.path.isfile(os.path.join(dirs[0], f[key])), f[key]
  # The mask is white where the view was inpainted (the inpainting convention).
  from PIL import Image  # pylint: disable=g-import-not-at-top
  mask = np.asarray(Image.open(os.path.join(dirs[0], cams["frames"][1]["mask"])))
  assert mask[:, -1].min() == 255 and mask.mean() < 128  # the right edge is new at +10


def test_renderer_plans_only_when_a_render_overflows(monkeypatch):
  c = _config()
  view = inputs.load_input(c.input, [])
  scene, _ = stages.initial_scene(c, view, stages.make_predictor(c))
  small = dataclasses.replace(scene, valid=np.asarray(scene.valid)
                              & (np.arange(scene.capacity) < scene.capacity // 8))
  renderer, planned = Renderer(c), []
  real = Renderer.capacity
  monkeypatch.setattr(Renderer, "capacity",
                      lambda self, *a, **k: planned.append(1) or real(self, *a, **k))
  cam = view.camera
  first = renderer(small, cam)
  renderer(small, Pose.yaw(10.0).camera(cam))
  assert len(planned) == 1 and int(first.overflow) == 0  # the second reused the capacity
  full = renderer(scene, cam)  # overflows the small scene's capacity: planned, rendered again
  assert len(planned) == 2 and int(full.overflow) == 0
  expected = rasterizer.render(scene, cam, **renderer.render_kwargs(
      renderer.capacity(scene, [cam])))
  np.testing.assert_allclose(full.rgb, np.asarray(expected.rgb), atol=1e-6)  # eager vs jit


def test_observe_and_fit_plan_only_when_a_render_overflows(monkeypatch):
  """observe reuses the last planned capacity and plans again when the scene outgrows
  it; a fit step that overflows is repeated after planning, so the fit equals one
  planned for the grown scene from the start."""
  c = _config()
  view = inputs.load_input(c.input, [])
  scene, depth0 = stages.initial_scene(c, view, stages.make_predictor(c))
  small = dataclasses.replace(scene, valid=np.asarray(scene.valid)
                              & (np.arange(scene.capacity) < scene.capacity // 8))
  planned = []
  real = Renderer.capacity
  monkeypatch.setattr(Renderer, "capacity",
                      lambda self, *a, **k: planned.append(1) or real(self, *a, **k))
  renderer, cam = Renderer(c), Pose.yaw(10.0).camera(view.camera)
  stages.observe(c, renderer, small, cam, view, depth0)
  stages.observe(c, renderer, small, view.camera, view, depth0)
  assert len(planned) == 1  # the second reused the capacity
  obs = stages.observe(c, renderer, scene, cam, view, depth0)  # overflows: planned again
  assert len(planned) == 2
  fresh = stages.observe(c, Renderer(c), scene, cam, view, depth0)
  for a, b in zip(obs, fresh):
    np.testing.assert_array_equal(a, b)

  state = stages.start(c, view, small, capacity=scene.capacity)
  key = jax.random.PRNGKey(3)
  fit = lambda r, s: stages.fit(c, r, s, iters=2, key=key, n_slots=2, geometry=False)
  renderer = Renderer(c)  # (observe's capacities hold the whole scene: a fresh one)
  fit(renderer, state)  # plans the fit's capacity for the small scene
  before = len(planned)
  state = dataclasses.replace(state, scene=gs.compact(scene, capacity=state.scene.capacity))
  lazy = fit(renderer, state)
  assert len(planned) > before  # the first step overflowed: planned, repeated
  eager = fit(Renderer(c), state)
  for a, b in zip(jax.tree_util.tree_leaves(lazy.scene), jax.tree_util.tree_leaves(eager.scene)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
