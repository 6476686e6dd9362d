"""The run's capacity bound: a pure rotation counts only rays no earlier frame saw (not
R0's whole hole again), the scene's capacity set from the bound holds the schedule, and
(not yet: see the xfail) the first pose's bound holds what it lifts."""

import numpy as np
import pytest

from configs import default
from fd_jax import backends
from fd_jax.completion import capacity, masking, stages
from fd_jax.completion.renderer import Renderer
from fd_jax.completion.schedule import Pose
from fd_jax.data import inputs
from fd_jax.splatting import gaussians as gs


@pytest.fixture(scope="module")
def lifted():
  """Bounds of (+20, +10) at 64x36 and what lifting each pose, as the loop does, added."""
  c = default.get_config("smoke")
  c.input.width, c.input.height = 64, 36
  poses = [Pose.yaw(20.0), Pose.yaw(10.0)]  # +10 lies between I0 and +20: little is new there
  view = inputs.load_input(c.input, [])
  predict = stages.make_predictor(c)
  scene0, depth0 = stages.initial_scene(c, view, predict)
  renderer = Renderer(c)
  observed = {p: masking.coverage_mask(renderer(scene0, p.camera(view.camera)).alpha,
                                       threshold=c.mask.alpha_threshold) for p in poses}
  d = int(c.predictor.new_view_downsample)
  bounds = capacity.hole_bound(c, view.camera, poses, observed)
  r0_holes = [-(-int(np.asarray(masking.dilate(~observed[p], pixels=d - 1)).sum()) // (d * d))
              for p in poses]
  total = capacity.scene_bound(c, view.camera, poses, scene0, observed, border=predict.border)
  state = stages.start(c, view, scene0, capacity=total)
  start_capacity, added = state.scene.capacity, []
  for pose in poses:
    cam = pose.camera(view.camera)
    obs = stages.observe(c, renderer, state.scene, cam, view, depth0)
    done = stages.complete_view(c, backends.build("inpaint", c), backends.build("depth", c),
                                obs, prompt="", seed=0)
    state, n = stages.lift(state, predict, done, cam, obs.hole, downsample=d)
    added.append(n)
  return dict(bounds=bounds, r0_holes=r0_holes, total=total, scene0=scene0, added=added,
              start_capacity=start_capacity, state=state)


def test_rotations_count_only_unseen_rays_and_the_capacity_holds_the_schedule(lifted):
  bounds, r0 = lifted["bounds"], lifted["r0_holes"]
  assert bounds[0] <= r0[0] and bounds[1] < r0[1] / 4  # +10 was mostly seen by I0 and +20
  # Two Gaussians per lifted block (the geometric predictor's layers).
  assert lifted["total"] == gs.num_valid(lifted["scene0"]) + 2 * sum(bounds)
  assert lifted["state"].scene.capacity == lifted["start_capacity"]  # never grown


@pytest.mark.xfail(strict=True, reason="hole_bound counts R0's hole without mask.dilate_px, "
                   "while the lifted hole is dilated by it (moved as it was; reported)")
def test_the_first_pose_bound_holds_its_lift(lifted):
  assert lifted["added"][0] <= 2 * lifted["bounds"][0]
