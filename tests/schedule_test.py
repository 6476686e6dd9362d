"""Tests for fd_jax.completion.schedule: presets, poses from the config, keys and pose cameras."""

import math
import re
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
  """A config.schedule stand-in that accepts values of any type (the other fields as
  configs/default.py has them)."""
  fields = default.get_config().schedule.to_dict()
  fields.update(angles=angles, preset=preset, backward=backward)
  return types.SimpleNamespace(**fields)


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
  assert poses == [Pose.yaw(a) for a in schedule.PRESETS[name]]


def test_default_config_schedule():
  c = default.get_config()
  assert schedule.poses_from_config(c.schedule) == [Pose.yaw(float(a))
                                                    for a in c.schedule.angles]
  c.schedule.angles = (5.0, -15.0)
  c.schedule.backward = 0.25
  back = Pose.yaw(0.0).backward(0.25)
  assert schedule.poses_from_config(c.schedule) == [Pose.yaw(5.0), Pose.yaw(-15.0), back]
  c.schedule.preset = "published_script"
  assert schedule.poses_from_config(c.schedule) == [Pose.yaw(-10.0), Pose.yaw(10.0), back]


def test_angles_are_converted_to_float_in_order():
  poses = schedule.poses_from_config(_schedule(angles=[3, "-7.5", 12.0]))
  assert poses == [Pose.yaw(3.0), Pose.yaw(-7.5), Pose.yaw(12.0)]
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
    (Pose.yaw(-30.0), "-30", "-30"),
    (Pose.yaw(10.0), "10", "+10"),
    (Pose.yaw(0.0), "0", "+00"),
    (Pose.yaw(5.0), "5", "+05"),
    (Pose.yaw(-5.0), "-5", "-05"),
    (Pose.yaw(2.5), "2.5", None),
    (Pose.yaw(0.0).backward(0.2), "back0.2", "back0.2"),
    (Pose.yaw(0.0).backward(1.0), "back1", "back1"),
    (Pose.yaw(10.0).backward(0.5), "back0.5_yaw+10", "back0.5_yaw+10"),
    (Pose.yaw(-20.0).backward(0.5), "back0.5_yaw-20", "back0.5_yaw-20"),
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
  c, axes = _centre_and_axes(Pose.yaw(yaw).camera(cam))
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
    moved = Pose.yaw(yaw).backward(back).camera(cam)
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
  c, axes = _centre_and_axes(Pose.yaw(0.0).backward(0.3).camera(cam))
  np.testing.assert_allclose(c, [0.0, 0.0, -0.3], atol=1e-6)
  np.testing.assert_allclose(axes, np.eye(3), atol=1e-6)


# --- evaluation_poses -----------------------------------------------------------------


def test_evaluation_poses_adds_the_input_and_sorts():
  poses = schedule.poses_from_config(_schedule(preset="outward10", backward=0.2))
  assert schedule.evaluation_poses(poses) == [
      *(Pose.yaw(a) for a in (-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0)),
      Pose.yaw(0.0).backward(0.2)]


def test_evaluation_poses_orders_backward_poses_last_and_dedups():
  poses = [Pose.yaw(10.0).backward(0.5), Pose.yaw(0.0).backward(0.2), Pose.yaw(5.0),
           Pose.yaw(0.0), Pose.yaw(-5.0).backward(0.2), Pose.yaw(5.0)]
  assert schedule.evaluation_poses(poses) == [
      Pose.yaw(0.0), Pose.yaw(5.0), Pose.yaw(-5.0).backward(0.2), Pose.yaw(0.0).backward(0.2),
      Pose.yaw(10.0).backward(0.5)]
  assert schedule.evaluation_poses([]) == [Pose.yaw(0.0)]


# --- general poses ----------------------------------------------------------------------


@pytest.mark.parametrize("make, axis", [(Pose.yaw, "y"), (Pose.pitch, "x"), (Pose.roll, "z")])
@pytest.mark.parametrize("deg", [-30.0, 7.5, 45.0])
def test_axis_constructors_match_scipy_rotations(make, axis, deg):
  """Columns = the new camera's axes in I0's frame: scipy's right-handed rotation about
  that axis (yaw holds rotate_yaw's float32 values, hence its tolerance)."""
  pose = make(deg)
  want = Rotation.from_euler(axis, deg, degrees=True).as_matrix()
  np.testing.assert_allclose(np.array(pose.rotation), want, atol=1e-7)
  assert pose.is_pure_rotation and pose.translation == (0.0, 0.0, 0.0)
  np.testing.assert_allclose(pose.yaw_pitch_roll(),
                             [deg if a == axis else 0.0 for a in "yxz"], atol=1e-5)


def test_pitch_looks_up_and_roll_turns_x_toward_y():
  z = np.array(Pose.pitch(10.0).rotation)[:, 2]
  assert z[1] < 0 and z[2] > 0  # toward -y: up, as OpenCV's y points down
  x = np.array(Pose.roll(10.0).rotation)[:, 0]
  assert x[1] > 0


def test_composition_and_yaw_pitch_roll_match_scipy():
  pose = Pose.yaw(20.0).then(Pose.pitch(-10.0)).then(Pose.roll(5.0))
  want = Rotation.from_euler("YXZ", [20.0, -10.0, 5.0], degrees=True).as_matrix()
  np.testing.assert_allclose(np.array(pose.rotation), want, atol=1e-7)
  np.testing.assert_allclose(pose.yaw_pitch_roll(), (20.0, -10.0, 5.0), atol=1e-5)
  assert pose.yaw_deg is None and pose.backward_m == 0.0  # not a published pose
  assert pose.key == "ypr+20-10+5"
  rng = np.random.default_rng(0)
  a, b = (Pose(Rotation.random(random_state=s).as_matrix(), rng.normal(size=3)) for s in (1, 2))
  np.testing.assert_allclose(a.then(b).matrix, a.matrix @ b.matrix, atol=1e-12)


def test_from_matrix_round_trips_and_checks_its_input():
  rot = Rotation.random(random_state=3).as_matrix()
  c2w = np.eye(4)
  c2w[:3, :3], c2w[:3, 3] = rot, [0.1, -0.2, 0.3]
  pose = Pose.from_matrix(c2w)
  np.testing.assert_array_equal(pose.matrix, c2w)
  assert not pose.is_pure_rotation
  assert hash(pose) == hash(Pose.from_matrix(c2w.tolist())) and pose == Pose(rot, c2w[:3, 3])
  with pytest.raises(UserError, match="last row"):
    Pose.from_matrix(np.eye(4)[:3])
  with pytest.raises(UserError, match="proper rotation"):
    Pose(np.diag([1.0, 1.0, -1.0]))
  with pytest.raises(UserError, match="3x3 rotation"):
    Pose(np.eye(3), (0.0, 0.0))
  with pytest.raises(UserError, match="does not match"):
    Pose(np.eye(3), published=(10.0, 0.0))


@pytest.mark.parametrize("yaw", [0.0, 10.0, -30.0, 2.5, 89.5])
def test_yaw_pose_camera_is_bit_identical_to_rotate_yaw(yaw):
  """The published path is rotate_yaw itself, and the general formula [R^T | 0] @ V gives
  the same bits for a yaw's rotation (it holds yaw_matrix's float32 values)."""
  for seed in (None, 5):
    cam, _, _ = _cam0(seed)
    want = np.asarray(camera.rotate_yaw(cam, yaw).viewmat)
    np.testing.assert_array_equal(np.asarray(Pose.yaw(yaw).camera(cam).viewmat), want)
    general = Pose(Pose.yaw(yaw).rotation)  # the same rotation, no published parametrisation
    assert general.published is None
    np.testing.assert_array_equal(np.asarray(general.camera(cam).viewmat), want)


def test_backward_pose_camera_is_bit_identical_to_move_backward():
  for yaw, back in ((0.0, 0.2), (10.0, 0.5)):
    cam, _, _ = _cam0(6)
    want = camera.move_backward(camera.rotate_yaw(cam, yaw), back).viewmat
    pose = Pose.yaw(yaw).backward(back)
    np.testing.assert_array_equal(np.asarray(pose.camera(cam).viewmat), np.asarray(want))
    # The general formula (centre at R (0, 0, -b) in I0's frame) agrees to float32.
    general = Pose(pose.rotation, pose.translation)
    np.testing.assert_allclose(np.asarray(general.camera(cam).viewmat), np.asarray(want),
                               atol=1e-6)
    np.testing.assert_allclose(pose.translation,
                               np.array(pose.rotation) @ [0.0, 0.0, -back], atol=1e-12)


def test_translated_pose_camera_centre_and_axes():
  """A general pose's camera, with I0 anywhere in the world (world-to-camera rot0, centre
  centre0): its centre is I0's frame point t in the world, its axes R's columns there."""
  pose = Pose.pitch(15.0).then(Pose.roll(-20.0)).translated((0.3, -0.1, -0.5))
  r, t = np.array(pose.rotation), np.array(pose.translation)
  np.testing.assert_allclose(t, r @ [0.3, -0.1, -0.5], atol=1e-12)
  for seed in (None, 7):
    cam, rot0, centre0 = _cam0(seed)
    c, axes = _centre_and_axes(pose.camera(cam))
    # I0's camera-to-world is (rot0^T, centre0): a point t of I0's frame is at centre0 + rot0^T t.
    np.testing.assert_allclose(c, centre0 + rot0.T @ t, atol=1e-5)
    np.testing.assert_allclose(axes, (rot0.T @ r).T, atol=1e-6)


def test_is_pure_rotation_and_accessors():
  assert Pose.yaw(10.0).is_pure_rotation and Pose.pitch(5.0).is_pure_rotation
  assert not Pose.yaw(10.0).backward(0.2).is_pure_rotation
  assert not Pose.roll(3.0).translated((0.0, 0.01, 0.0)).is_pure_rotation
  assert Pose.yaw(10.0).yaw_deg == 10.0 and Pose.yaw(10.0).backward_m == 0.0
  assert Pose.yaw(10.0).backward(0.2).backward_m == 0.2
  assert Pose.pitch(5.0).yaw_deg is None and Pose.pitch(5.0).backward_m == 0.0
  # A second move backward leaves the published parametrisation.
  twice = Pose.yaw(10.0).backward(0.2).backward(0.1)
  assert twice.published is None
  np.testing.assert_allclose(twice.translation, Pose.yaw(10.0).backward(0.3).translation,
                             atol=1e-12)


def test_general_keys_are_readable_unique_and_sorted_after_published_poses():
  poses = [Pose.pitch(10.0), Pose.roll(-5.0), Pose.yaw(10.0).then(Pose.pitch(5.0)),
           Pose.pitch(10.0).translated((0.1, 0.0, -0.2)), Pose.yaw(-10.0),
           Pose.yaw(0.0).backward(0.2)]
  assert [p.key for p in poses[:4]] == [  # the last centre: Rx(10) (0.1, 0, -0.2)
      "ypr+0+10+0", "ypr+0+0-5", "ypr+10+5+0", "ypr+0+10+0_xyz+0.1+0.0347-0.197"]
  assert all(p.file_tag == p.key for p in poses[:4])
  out = schedule.evaluation_poses(poses)
  assert out[:3] == [Pose.yaw(-10.0), Pose.yaw(0.0), Pose.yaw(0.0).backward(0.2)]
  assert [p.key for p in out[3:]] == sorted(p.key for p in poses[:4])
  assert out == sorted(out)
  with pytest.raises(UserError, match="share the key"):
    schedule.evaluation_poses([Pose.pitch(10.0), Pose.pitch(10.00001)])


def test_check_poses():
  poses = [Pose.yaw(10.0), Pose.pitch(5.0)]
  assert schedule.check_poses(tuple(poses)) == poses
  for bad, match in (([], "non-empty"), ([10.0], "non-empty list of schedule.Pose"),
                     ([Pose.pitch(5.0), Pose.pitch(5.0)], "repeat")):
    with pytest.raises(UserError, match=match):
      schedule.check_poses(bad)


# --- camera paths and trajectory files as schedules -----------------------------------


def _path_cfg(**fields):
  c = default.get_config("smoke").schedule
  for k, v in fields.items():
    setattr(c, k, v)
  return c


def test_a_path_replaces_the_angles_with_its_steps():
  poses = schedule.poses_from_config(_path_cfg(path="backward:0.5:2,turn_left:30:3"))
  assert len(poses) == 5
  np.testing.assert_allclose(poses[1].translation, (0.0, 0.0, -0.5), atol=1e-12)
  assert poses[1].is_pure_rotation is False
  np.testing.assert_allclose(poses[-1].translation, (0.0, 0.0, -0.5), atol=1e-12)
  want = Rotation.from_euler("y", -30, degrees=True).as_matrix()  # turn_left: toward -x
  np.testing.assert_allclose(np.asarray(poses[-1].rotation), want, atol=1e-12)
  assert [p.key for p in poses][:2] == ["ypr+0+0+0_xyz+0+0-0.25", "ypr+0+0+0_xyz+0+0-0.5"]


def test_an_orbit_needs_the_pivot_and_takes_i0s_median_depth():
  cfg = _path_cfg(path="orbit:20:2")
  assert schedule.needs_pivot(cfg)
  assert not schedule.needs_pivot(_path_cfg(path="orbit:20:2", orbit_pivot_m=3.0))
  assert not schedule.needs_pivot(_path_cfg(path="forward:0.2:1"))
  depth = np.full((4, 5), 2.0, np.float32)
  depth[0] = np.nan
  assert schedule.pivot_depth(cfg, depth, default=9.0) == 2.0
  assert schedule.pivot_depth(cfg, None, default=9.0) == 9.0
  assert schedule.pivot_depth(_path_cfg(orbit_pivot_m=3.0), depth, default=9.0) == 3.0
  end = schedule.poses_from_config(cfg, pivot=2.0)[-1]
  a = math.radians(20.0)  # the pivot 2 m ahead stays on the optical axis
  np.testing.assert_allclose(end.translation, (2 * math.sin(a), 0, 2 * (1 - math.cos(a))),
                             atol=1e-12)


def test_a_trajectory_file_replays_the_poses_it_was_written_from(tmp_path):
  from fd_jax.data import trajectory  # pylint: disable=g-import-not-at-top
  poses = schedule.poses_from_config(_path_cfg(path="right:0.2:2,look_up:10:1"))
  records = [trajectory.CameraRecord(np.asarray(p.matrix, np.float64), 50.0, 50.0, 32.0,
                                     24.0, 64, 48) for p in poses]
  path = str(tmp_path / "transforms.json")
  trajectory.write_transforms(path, records)
  replay = schedule.poses_from_config(_path_cfg(trajectory=path))
  assert [p.key for p in replay] == [p.key for p in poses]
  for a, b in zip(replay, poses):
    np.testing.assert_allclose(a.matrix, b.matrix, atol=1e-12)
  # Relative to its first camera: that camera is I0, the others follow from it.
  first = schedule.poses_from_config(_path_cfg(trajectory=path, trajectory_frame="first"))
  assert len(first) == 2
  np.testing.assert_allclose(first[0].translation, (0.1, 0.0, 0.0), atol=1e-12)


@pytest.mark.parametrize("fields,match", [
    (dict(path="sideways:1:2"), "schedule.path entry 1 'sideways:1:2': unknown move 'sideways'"),
    (dict(path="forward:0.5"), "entry 1 'forward:0.5': missing a number of steps; write "
                               "'forward:AMOUNT:STEPS'"),
    (dict(path="forward:0.2:1,backward:0.2:1,forward:0.2:1"),
     "camera 2 repeats camera 0"),
    (dict(path="forward:0.2:1", trajectory="x.json"), "both set; give one camera path"),
    (dict(trajectory="/nonexistent/t.json"), "/nonexistent/t.json"),
    (dict(trajectory="t.json", trajectory_frame="world"), "trajectory_frame 'world' is unknown"),
])
def test_path_and_trajectory_errors_name_the_entry(fields, match):
  with pytest.raises(UserError, match=re.escape(match)):
    schedule.poses_from_config(_path_cfg(**fields))
