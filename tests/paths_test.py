"""Tests for fd_jax.completion.paths (named camera moves -> camera-to-I0 matrices)."""

import math

import numpy as np
import pytest

from fd_jax.completion import paths, schedule
from fd_jax.errors import UserError
from fd_jax.splatting import camera


def _cam0():
  return camera.make_camera(fx=100.0, fy=100.0, cx=80.0, cy=48.0, width=160, height=96)


def _in_camera(c2w, point_i0):
  """The I0-frame point in the camera of `c2w` (float64)."""
  w2c = np.linalg.inv(c2w)
  return w2c[:3, :3] @ np.asarray(point_i0, np.float64) + w2c[:3, 3]


# --- parsing ----------------------------------------------------------------------------


def test_parse_string_list_and_tuples():
  want = [paths.Move("backward", 0.5, 3), paths.Move("turn_left", 30.0, 3)]
  assert paths.parse_path("backward:0.5:3,turn_left:30:3") == want
  assert paths.parse_path(" backward:0.5:3 , turn_left:30:3 ") == want
  assert paths.parse_path(["backward:0.5:3", "turn_left:30:3"]) == want
  assert paths.parse_path(("backward:0.5:3,turn_left:30:3",)) == want
  assert paths.parse_path([("backward", 0.5, 3), ("turn_left", "30", 3.0)]) == want
  assert [m.spec for m in want] == ["backward:0.5:3", "turn_left:30:3"]
  exact = paths.Move("left", 0.1 + 0.2, 7)
  assert paths.parse_path(exact.spec) == [exact]  # the spec string round-trips
  assert paths.parse_path("orbit:-20:4") == [paths.Move("orbit", -20.0, 4)]


@pytest.mark.parametrize("spec, match", [
    ("forwards:0.5:3", r"camera path entry 1 'forwards:0.5:3': unknown move 'forwards'; use "
     r"one of forward, backward, right, left, turn_right, turn_left, look_up, look_down, "
     r"orbit"),
    ("forward:0.5:3,turn_left", r"entry 2 'turn_left': missing an amount and a number of "
     r"steps; write 'turn_left:AMOUNT:STEPS' \(amount in degrees\)"),
    ("left:0.3", r"entry 1 'left:0.3': missing a number of steps; write 'left:AMOUNT:STEPS' "
     r"\(amount in metres\)"),
    ("left:0.3:", r"entry 1 'left:0.3:': missing a number of steps"),
    ("left::2", r"entry 1 'left::2': missing an amount; write 'left:AMOUNT:STEPS'"),
    ("left::", r"entry 1 'left::': missing an amount and a number of steps"),
    ("left:far:2", r"entry 1 'left:far:2': amount 'far' is not a number"),
    ("left:0.3:two", r"steps 'two' is not a number"),
    ("left:nan:2", r"amount 'nan' is not finite"),
    ("left:0.3:inf", r"steps 'inf' is not finite"),
    ("left:0.3:0", r"entry 1 'left:0.3:0': steps '0' must be a whole number of at least 1"),
    ("left:0.3:-1", r"steps '-1' must be a whole number"),
    ("left:0.3:1.5", r"steps '1.5' must be a whole number"),
    ("left:0.3:2:9", r"has 4 fields"),
    ("forward:1:1,,left:1:1", r"entry 2 '': no move name"),
    ("", r"camera path is empty; give at least one move"),
    ([], r"camera path is empty"),
    ([("left", float("inf"), 2)], r"entry 1 \('left', inf, 2\): amount inf is not finite"),
    ([("left", True, 2)], r"amount True is not a number"),
    (3.0, r"camera path must be a string or a list of moves, got float"),
])
def test_parse_errors_name_the_entry_and_the_fix(spec, match):
  with pytest.raises(UserError, match=match) as e:
    paths.parse_path(spec)
  assert "\n" not in str(e.value)


def test_parse_errors_name_the_source():
  with pytest.raises(UserError, match=r"^schedule.path entry 1 'up:1:1': unknown move"):
    paths.parse_path("up:1:1", what="schedule.path")


# --- transforms -------------------------------------------------------------------------


def test_steps_split_the_amount_evenly_and_every_matrix_is_rigid():
  out = paths.path_transforms("forward:0.6:3,turn_right:45:3,look_up:20:2,orbit:30:2",
                              pivot_depth=2.0)
  assert len(out) == 10
  for m in out:
    assert m.shape == (4, 4) and m.dtype == np.float64
    np.testing.assert_allclose(m[:3, :3].T @ m[:3, :3], np.eye(3), atol=1e-12)
    assert np.linalg.det(m[:3, :3]) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(m[3], [0, 0, 0, 1])
  np.testing.assert_allclose([m[2, 3] for m in out[:3]], [0.2, 0.4, 0.6], atol=1e-12)
  np.testing.assert_allclose(out[3][:3, 3], [0, 0, 0.6], atol=1e-12)  # turning stays put


@pytest.mark.parametrize("spec, centre", [
    ("forward:0.5:1", (0, 0, 0.5)), ("backward:0.5:1", (0, 0, -0.5)),
    ("right:0.3:1", (0.3, 0, 0)), ("left:0.3:1", (-0.3, 0, 0)),
    ("forward:-0.5:1", (0, 0, -0.5)),
    # Moves are in the CURRENT camera's frame: forward after a right turn goes along +x.
    ("turn_right:90:1,forward:1:1", (1, 0, 0)),
    ("turn_left:90:1,forward:1:1", (-1, 0, 0)),
    ("look_up:90:1,forward:1:1", (0, -1, 0)),  # up is -y in OpenCV axes
    ("forward:1:1,turn_right:90:1", (0, 0, 1)),
])
def test_translations_and_chaining(spec, centre):
  np.testing.assert_allclose(paths.path_transforms(spec)[-1][:3, 3], centre, atol=1e-12)


def test_turn_right_matches_the_project_yaw_convention():
  """A point straight ahead lands left of centre (x < 0): the camera turned toward +x."""
  c2w = paths.path_transforms("turn_right:30:1")[0]
  p = _in_camera(c2w, (0, 0, 2))
  assert p[0] < 0 and abs(p[1]) < 1e-12
  # The same rotation as camera.yaw_matrix (a world-to-camera update).
  np.testing.assert_allclose(np.linalg.inv(c2w), np.asarray(camera.yaw_matrix(30.0)),
                             atol=1e-6)
  np.testing.assert_allclose(paths.path_transforms("turn_left:30:1")[0],
                             paths.path_transforms("turn_right:-30:1")[0], atol=0)


@pytest.mark.parametrize("yaw, back", [(10.0, 0.0), (-20.0, 0.3), (0.0, 0.5), (30.0, 0.2)])
def test_agrees_with_schedule_pose(yaw, back):
  """Pose(yaw, backward) = turn by yaw, then move back along the turned camera's -z."""
  spec = f"turn_right:{yaw}:1" + (f",backward:{back}:1" if back else "")
  c2w = paths.path_transforms(spec)[-1]
  pose = schedule.Pose.yaw(yaw).backward(back) if back else schedule.Pose.yaw(yaw)
  viewmat = np.asarray(pose.camera(_cam0()).viewmat, np.float64)
  np.testing.assert_allclose(np.linalg.inv(c2w), viewmat, atol=1e-6)


def test_a_chain_agrees_with_composed_camera_updates():
  """Reference: the same moves applied one by one with fd_jax.splatting.camera's
  world-to-camera updates (rotate_yaw, translate)."""
  spec = "right:0.2:2,turn_left:25:1,forward:0.4:2,turn_right:40:2,backward:0.3:1,left:0.1:1"
  got = paths.path_transforms(spec)
  cam, want = _cam0(), []
  for m in paths.parse_path(spec):
    for _ in range(m.steps):
      a = m.amount / m.steps
      if m.name in ("turn_right", "turn_left"):
        cam = camera.rotate_yaw(cam, a if m.name == "turn_right" else -a)
      else:
        offset = {"right": (a, 0, 0), "left": (-a, 0, 0), "forward": (0, 0, a),
                  "backward": (0, 0, -a)}[m.name]
        cam = camera.translate(cam, np.asarray(offset, np.float32))
      want.append(np.asarray(cam.viewmat, np.float64))
  assert len(got) == len(want) == 9
  for g, w in zip(got, want):
    np.testing.assert_allclose(np.linalg.inv(g), w, atol=1e-5)


@pytest.mark.parametrize("name, sign", [("look_up", 1.0), ("look_down", -1.0)])
def test_look_up_turns_toward_minus_y(name, sign):
  """A point above I0's axis (y < 0 is up) comes onto the optical axis after look_up."""
  point = (0.0, -sign * 1.0, 3.0)
  c2w = paths.path_transforms(f"{name}:{math.degrees(math.atan(1 / 3))}:1")[0]
  np.testing.assert_allclose(_in_camera(c2w, point), [0, 0, math.sqrt(10)], atol=1e-12)
  np.testing.assert_allclose(c2w[:3, 3], 0, atol=0)


@pytest.mark.parametrize("amount", [30.0, -45.0, 90.0])
def test_orbit_keeps_the_pivot_centred(amount):
  d = 2.5
  out = paths.path_transforms(f"orbit:{amount}:3", pivot_depth=d)
  for k, c2w in enumerate(out, 1):
    a = math.radians(amount * k / 3)
    np.testing.assert_allclose(_in_camera(c2w, (0, 0, d)), [0, 0, d], atol=1e-12)
    np.testing.assert_allclose(c2w[:3, 3], [d * math.sin(a), 0, d * (1 - math.cos(a))],
                               atol=1e-12)
  # Its rotation is that of turning the other way: the camera moved right, looks left.
  np.testing.assert_allclose(out[-1][:3, :3],
                             paths.path_transforms(f"turn_left:{amount}:1")[0][:3, :3],
                             atol=1e-12)


def test_orbit_chains_about_the_same_pivot_and_closes():
  d = 1.7
  once = paths.path_transforms("orbit:360:8", pivot_depth=d)
  np.testing.assert_allclose(once[-1], np.eye(4), atol=1e-12)
  split = paths.path_transforms("orbit:20:1,orbit:40:1", pivot_depth=d)[-1]
  np.testing.assert_allclose(split, paths.path_transforms("orbit:60:1", pivot_depth=d)[0],
                             atol=1e-12)


@pytest.mark.parametrize("pivot", [None, 0.0, -1.0, float("nan"), float("inf"), "far"])
def test_orbit_needs_a_pivot_depth(pivot):
  with pytest.raises(UserError, match="an orbit needs a positive, finite pivot depth"):
    paths.path_transforms("forward:1:1,orbit:30:2", pivot_depth=pivot)
  assert len(paths.path_transforms("forward:1:1", pivot_depth=pivot)) == 1  # no orbit


def test_start_pose_and_moves_as_objects():
  start = paths.path_transforms("turn_right:90:1")[0]
  moves = paths.parse_path("forward:2:2")
  out = paths.path_transforms(moves, start=start)
  np.testing.assert_allclose([m[:3, 3] for m in out], [[1, 0, 0], [2, 0, 0]], atol=1e-12)
