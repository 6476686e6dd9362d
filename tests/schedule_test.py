"""Tests for fd_jax.completion.schedule: presets, poses from the config, keys and pose cameras."""

import math
import types

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from configs import default
from fd_jax.completion import schedule
from fd_jax.completion.schedule import Pose
from fd_jax.data import replica
from fd_jax.errors import UserError
from fd_jax.splatting import camera


def _schedule(angles=(10.0, -10.0), preset="", backward=0.0):
  """A config.schedule stand-in that accepts values of any type."""
  return types.SimpleNamespace(angles=angles, preset=preset, backward=backward)


# --- presets and poses_from_config ----------------------------------------------------


def test_presets():
  assert schedule.PRESETS["outward10"] == (10.0, -10.0, 20.0, -20.0, 30.0, -30.0)
  assert schedule.PRESETS["outward5"] == (5.0, -5.0, 10.0, -10.0, 15.0, -15.0, 20.0, -20.0,
                                          25.0, -25.0, 30.0, -30.0)
  assert schedule.PRESETS["ascending"] == (-30.0, -20.0, -10.0, 10.0, 20.0, 30.0)
  assert schedule.PRESETS["published_script"] == (-10.0, 10.0)
  # The paper's table order is the Replica-20 ground-truth order.
  assert schedule.PRESETS["ascending"] == tuple(replica.ANGLES)


@pytest.mark.parametrize("name", sorted(schedule.PRESETS))
def test_preset_replaces_the_angles(name):
  poses = schedule.poses_from_config(_schedule(angles=(1.0, 2.0), preset=name))
  assert poses == [Pose(a) for a in schedule.PRESETS[name]]


def test_default_config_schedule():
  c = default.get_config()
  assert schedule.poses_from_config(c.schedule) == [Pose(float(a)) for a in c.schedule.angles]
  c.schedule.angles = (5.0, -15.0)
  c.schedule.backward = 0.25
  assert schedule.poses_from_config(c.schedule) == [Pose(5.0), Pose(-15.0), Pose(0.0, 0.25)]
  c.schedule.preset = "published_script"
  assert schedule.poses_from_config(c.schedule) == [Pose(-10.0), Pose(10.0), Pose(0.0, 0.25)]


def test_angles_are_converted_to_float_in_order():
  poses = schedule.poses_from_config(_schedule(angles=[3, "-7.5", 12.0]))
  assert poses == [Pose(3.0), Pose(-7.5), Pose(12.0)]
  assert all(isinstance(p.yaw_deg, float) for p in poses)


@pytest.mark.parametrize("cfg, match", [
    (_schedule(angles=()), "empty"),
    (_schedule(angles=(10.0, 90.0)), "outside"),
    (_schedule(angles=(-90.0,)), "outside"),
    (_schedule(angles=(120.0,)), "outside"),
    (_schedule(angles=(10.0, -10.0, 10.0)), "repeats"),
    (_schedule(angles=(10, 10.0)), "repeats"),
    (_schedule(angles=("ten",)), "must be numbers"),
    (_schedule(angles=(None,)), "must be numbers"),
    (_schedule(preset="outward7"), "unknown schedule.preset"),
    (_schedule(backward=-0.1), "backward must be >= 0"),
])
def test_poses_from_config_errors(cfg, match):
  with pytest.raises(UserError, match=match):
    schedule.poses_from_config(cfg)


def test_unknown_preset_lists_the_presets():
  with pytest.raises(UserError) as info:
    schedule.poses_from_config(_schedule(preset="spiral"))
  for name in schedule.PRESETS:
    assert name in str(info.value)


def test_near_limit_angles_are_accepted():
  poses = schedule.poses_from_config(_schedule(angles=(89.5, -89.5)))
  assert [p.yaw_deg for p in poses] == [89.5, -89.5]


# --- keys and file tags ---------------------------------------------------------------


@pytest.mark.parametrize("pose, key, tag", [
    (Pose(-30.0), "-30", "-30"),
    (Pose(10.0), "10", "+10"),
    (Pose(0.0), "0", "+00"),
    (Pose(5.0), "5", "+05"),
    (Pose(-5.0), "-5", "-05"),
    (Pose(2.5), "2.5", None),
    (Pose(0.0, 0.2), "back0.2", "back0.2"),
    (Pose(0.0, 1.0), "back1", "back1"),
    (Pose(10.0, 0.5), "back0.5_yaw+10", "back0.5_yaw+10"),
    (Pose(-20.0, 0.5), "back0.5_yaw-20", "back0.5_yaw-20"),
])
def test_key_and_file_tag(pose, key, tag):
  assert pose.key == key
  if tag is not None:
    assert pose.file_tag == tag


def test_keys_of_distinct_poses_are_distinct():
  poses = schedule.evaluation_poses(
      schedule.poses_from_config(_schedule(preset="outward5", backward=0.2)))
  assert len({p.key for p in poses}) == len(poses)
  assert len({p.file_tag for p in poses}) == len(poses)


def test_file_tags_of_accepted_non_integer_angles_are_distinct():
  poses = schedule.evaluation_poses(
      schedule.poses_from_config(_schedule(angles=(2.5, 2.0, 0.4, -10.0))))
  assert len({p.file_tag for p in poses}) == len(poses)


# --- Pose.camera ----------------------------------------------------------------------


def _cam0(seed=None):
  """Camera at the origin, or a randomly posed one (rotation R, centre C) with seed."""
  kw = dict(fx=50.0, fy=50.0, cx=32.0, cy=24.0, width=64, height=48)
  if seed is None:
    return camera.make_camera(**kw), np.eye(3), np.zeros(3)
  rot = Rotation.random(random_state=seed).as_matrix()
  centre = np.random.default_rng(seed).normal(size=3)
  v = np.eye(4)
  v[:3, :3], v[:3, 3] = rot, -rot @ centre
  return camera.make_camera(viewmat=v, **kw), rot, centre


def _centre_and_axes(cam):
  """World centre and world directions of the camera's x, y, z axes (rows)."""
  v = np.asarray(cam.viewmat, np.float64)
  return -v[:3, :3].T @ v[:3, 3], v[:3, :3]


@pytest.mark.parametrize("yaw", [0.0, 10.0, -30.0, 45.0])
def test_pose_camera_yaw_turns_about_the_own_y_axis(yaw):
  cam, rot, centre = _cam0(seed=3)
  c, axes = _centre_and_axes(Pose(yaw).camera(cam))
  np.testing.assert_allclose(c, centre, atol=1e-5)  # Pure rotation: the centre stays.
  a = math.radians(yaw)
  # In the old camera's axes the new z axis is (sin a, 0, cos a): toward +x for a > 0.
  np.testing.assert_allclose(axes[2], rot.T @ [math.sin(a), 0.0, math.cos(a)], atol=1e-6)
  np.testing.assert_allclose(axes[1], rot[1], atol=1e-6)  # Same y axis.
  np.testing.assert_allclose(axes[0], rot.T @ [math.cos(a), 0.0, -math.sin(a)], atol=1e-6)


@pytest.mark.parametrize("yaw, back", [(0.0, 0.2), (20.0, 0.5), (-30.0, 1.0)])
def test_pose_camera_yaw_then_backward(yaw, back):
  """The centre moves `back` metres along -z of the YAWED camera."""
  for seed in (None, 4):
    cam, rot, centre = _cam0(seed)
    moved = Pose(yaw, back).camera(cam)
    c, axes = _centre_and_axes(moved)
    a = math.radians(yaw)
    z_new = rot.T @ [math.sin(a), 0.0, math.cos(a)]
    np.testing.assert_allclose(c, centre - back * z_new, atol=1e-5)
    np.testing.assert_allclose(axes[2], z_new, atol=1e-6)  # Orientation of the yaw only.
    # A point straight ahead of the input camera is `back` metres further away on axis.
    ahead = centre + 2.0 * rot[2]
    v = np.asarray(moved.viewmat, np.float64)
    p = v[:3, :3] @ ahead + v[:3, 3]
    assert p[2] == pytest.approx(2.0 * math.cos(a) + back, abs=1e-5)
  assert moved.width == 64 and moved.height == 48
  assert float(moved.fx) == 50.0 and float(moved.cx) == 32.0


def test_pose_camera_at_origin_backward_only():
  cam, _, _ = _cam0()
  c, axes = _centre_and_axes(Pose(0.0, 0.3).camera(cam))
  np.testing.assert_allclose(c, [0.0, 0.0, -0.3], atol=1e-6)
  np.testing.assert_allclose(axes, np.eye(3), atol=1e-6)


# --- evaluation_poses -----------------------------------------------------------------


def test_evaluation_poses_adds_the_input_and_sorts():
  poses = schedule.poses_from_config(_schedule(preset="outward10", backward=0.2))
  assert schedule.evaluation_poses(poses) == [
      Pose(-30.0), Pose(-20.0), Pose(-10.0), Pose(0.0), Pose(10.0), Pose(20.0), Pose(30.0),
      Pose(0.0, 0.2)]


def test_evaluation_poses_orders_backward_poses_last_and_dedups():
  poses = [Pose(10.0, 0.5), Pose(0.0, 0.2), Pose(5.0), Pose(0.0), Pose(-5.0, 0.2), Pose(5.0)]
  assert schedule.evaluation_poses(poses) == [
      Pose(0.0), Pose(5.0), Pose(-5.0, 0.2), Pose(0.0, 0.2), Pose(10.0, 0.5)]
  assert schedule.evaluation_poses([]) == [Pose(0.0)]
