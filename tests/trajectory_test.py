"""Tests for fd_jax.data.trajectory (Nerfstudio transforms.json / camera_path.json)."""

import dataclasses
import json
import math

import numpy as np
import pytest
from PIL import Image

from fd_jax.data import trajectory
from fd_jax.errors import UserError


def _rigid(seed):
  """A random rigid camera-to-world float64 [4, 4] (rotation by QR, det +1)."""
  rng = np.random.default_rng(seed)
  q, r = np.linalg.qr(rng.normal(size=(3, 3)))
  q = q * np.sign(np.diag(r))
  if np.linalg.det(q) < 0:
    q[:, 0] *= -1
  m = np.eye(4)
  m[:3, :3], m[:3, 3] = q, rng.normal(size=3)
  return m


def _write(path, obj):
  path.write_text(json.dumps(obj))
  return str(path)


def _gl_camera_at(centre):
  """OpenGL camera-to-world: identity rotation (looking along world -z), at `centre`."""
  m = np.eye(4)
  m[:3, 3] = centre
  return m


# --- conversion and round trip ------------------------------------------------------------


def test_opengl_camera_looks_along_its_minus_z():
  """In OpenGL axes the camera looks along -z with y up: in OpenCV axes the point in
  front has positive depth, and a point above it has negative y (up)."""
  rec = trajectory.CameraRecord(trajectory.opengl_to_opencv(_gl_camera_at((1, 2, 3))),
                                100.0, 100.0, 32.0, 24.0, 64, 48)
  np.testing.assert_array_equal(rec.c2w[:3, :3], np.diag([1.0, -1.0, -1.0]))
  for point, want in [((1, 2, -2), (0, 0, 5)), ((1, 3, -2), (0, -1, 5))]:
    p = rec.viewmat @ np.array([*point, 1.0])
    np.testing.assert_allclose(p[:3], want, atol=1e-12)
  np.testing.assert_allclose(np.asarray(rec.camera().viewmat), rec.viewmat, atol=1e-6)
  np.testing.assert_allclose(rec.viewmat @ rec.c2w, np.eye(4), atol=1e-12)
  np.testing.assert_array_equal(trajectory.opencv_to_opengl(rec.c2w), _gl_camera_at((1, 2, 3)))


def test_write_then_read_is_exact(tmp_path):
  cams = [trajectory.CameraRecord(_rigid(s), 500.0 + s / 3, 498.25, 320.1 + s, 239.9, 640,
                                  480 + 2 * s) for s in range(5)]
  path = str(tmp_path / "out" / "transforms.json")
  trajectory.write_transforms(path, cams, file_paths=[f"images/{i:03d}.png" for i in range(5)])
  back = trajectory.read_transforms(path)
  assert len(back) == 5
  for a, b in zip(cams, back):
    np.testing.assert_array_equal(a.c2w, b.c2w)
    assert (a.fx, a.fy, a.cx, a.cy, a.width, a.height) == (b.fx, b.fy, b.cx, b.cy, b.width,
                                                          b.height)
  meta = json.loads(open(path).read())
  assert meta["camera_model"] == "OPENCV"
  frame = meta["frames"][2]
  assert frame["file_path"] == "images/002.png" and (frame["w"], frame["h"]) == (640, 484)
  gl = np.array(frame["transform_matrix"])
  np.testing.assert_array_equal(gl[:, 0], cams[2].c2w[:, 0])  # x kept, y and z negated
  np.testing.assert_array_equal(gl[:3, 1:3], -cams[2].c2w[:3, 1:3])
  np.testing.assert_array_equal(gl[:, 3], cams[2].c2w[:, 3])
  trajectory.write_transforms(path, cams[:1])
  assert "file_path" not in json.loads(open(path).read())["frames"][0]
  assert trajectory.read_trajectory(path)[0].c2w.tolist() == cams[0].c2w.tolist()


# --- transforms.json ----------------------------------------------------------------------


def test_transforms_with_shared_and_per_frame_intrinsics(tmp_path):
  meta = {"camera_model": "OPENCV", "fl_x": 600.0, "fl_y": 590.0, "cx": 599.5, "cy": 339.5,
          "w": 1200, "h": 680, "k1": 0.01,
          "frames": [{"file_path": "images/a.png", "transform_matrix": _rigid(1).tolist()},
                     {"file_path": "images/b.png", "transform_matrix": _rigid(2)[:3].tolist(),
                      "fl_x": 300.0, "fl_y": 301.0, "cx": 150.0, "cy": 85.0, "w": 300,
                      "h": 170}]}
  a, b = trajectory.read_transforms(_write(tmp_path / "transforms.json", meta))
  assert (a.fx, a.fy, a.cx, a.cy, a.width, a.height) == (600.0, 590.0, 599.5, 339.5, 1200, 680)
  assert (b.fx, b.fy, b.cx, b.cy, b.width, b.height) == (300.0, 301.0, 150.0, 85.0, 300, 170)
  np.testing.assert_array_equal(a.c2w, trajectory.opengl_to_opencv(_rigid(1)))
  np.testing.assert_array_equal(b.c2w, trajectory.opengl_to_opencv(_rigid(2)))  # 3x4 given


def test_blender_camera_angle_x_takes_the_size_from_the_image(tmp_path):
  """The NeRF synthetic layout: camera_angle_x only, file_path without its suffix."""
  (tmp_path / "train").mkdir()
  Image.fromarray(np.zeros((60, 80, 3), np.uint8)).save(tmp_path / "train" / "r_0.png")
  meta = {"camera_angle_x": 0.6911112070083618,
          "frames": [{"file_path": "./train/r_0", "rotation": 0.012566370614359171,
                      "transform_matrix": _rigid(3).tolist()}]}
  (rec,) = trajectory.read_trajectory(_write(tmp_path / "transforms_train.json", meta))
  assert (rec.width, rec.height, rec.cx, rec.cy) == (80, 60, 40.0, 30.0)
  assert rec.fx == rec.fy == pytest.approx(40.0 / math.tan(0.6911112070083618 / 2))
  meta["w"], meta["h"] = 800, 800
  (rec,) = trajectory.read_transforms(_write(tmp_path / "t.json", meta))
  assert rec.fx == pytest.approx(400.0 / math.tan(0.6911112070083618 / 2))


# --- camera_path.json ---------------------------------------------------------------------


def _nerfstudio_camera_path(c2ws_gl, fov=50.0, width=640, height=360):
  """The layout the Nerfstudio viewer's render panel exports (nerfstudio/viewer/
  render_panel.py): keyframes plus an interpolated camera_path of flattened 4x4
  camera-to-world matrices, vertical fov in degrees and aspect."""
  return {
      "default_fov": fov, "default_transition_sec": 2.0,
      "keyframes": [{"matrix": c2ws_gl[0].flatten().tolist(), "fov": fov,
                     "aspect": width / height, "override_transition_enabled": False,
                     "override_transition_sec": None}],
      "camera_type": "perspective", "render_height": height, "render_width": width,
      "fps": 30, "seconds": 1.0, "is_cycle": False, "smoothness_value": 0.5,
      "camera_path": [{"camera_to_world": m.flatten().tolist(), "fov": fov,
                       "aspect": width / height} for m in c2ws_gl],
  }


def test_nerfstudio_camera_path(tmp_path):
  c2ws = [_rigid(s) for s in range(4)]
  path = _write(tmp_path / "camera_path.json", _nerfstudio_camera_path(c2ws))
  recs = trajectory.read_camera_path(path)
  assert [trajectory.opencv_to_opengl(r.c2w).tolist() for r in recs] == [
      m.tolist() for m in c2ws]  # flattened row by row: translation at 3, 7, 11
  f = 0.5 * 360 / math.tan(math.radians(25.0))  # fov is the VERTICAL field of view
  for r in recs:
    assert (r.fx, r.fy, r.cx, r.cy, r.width, r.height) == (pytest.approx(f), pytest.approx(f),
                                                           320.0, 180.0, 640, 360)
  assert len(trajectory.read_trajectory(path)) == 4


def test_write_camera_path_then_read(tmp_path):
  cams = [trajectory.CameraRecord(_rigid(s), 300.0, 310.5, 160.0, 90.0, 320, 180)
          for s in range(3)]
  path = str(tmp_path / "camera_path.json")
  trajectory.write_camera_path(path, cams, fps=24)
  meta = json.loads(open(path).read())
  assert (meta["render_width"], meta["render_height"], meta["fps"], meta["seconds"]) == (
      320, 180, 24.0, 0.125)
  assert len(meta["keyframes"]) == len(meta["camera_path"]) == 3
  assert meta["keyframes"][1]["matrix"] == meta["camera_path"][1]["camera_to_world"]
  back = trajectory.read_trajectory(path)
  for a, b in zip(cams, back):
    np.testing.assert_array_equal(a.c2w, b.c2w)
    assert b.fy == pytest.approx(a.fy, rel=1e-12) and b.fx == b.fy  # fx is not stored
    assert (b.cx, b.cy, b.width, b.height) == (160.0, 90.0, 320, 180)
  with pytest.raises(ValueError, match="one image size"):
    trajectory.write_camera_path(path, [cams[0], dataclasses.replace(cams[1], width=64)],
                                 fps=24)


def test_relative_to_makes_the_reference_the_identity():
  cams = [trajectory.CameraRecord(_rigid(s), 1.0, 1.0, 0.5, 0.5, 1, 1) for s in range(3)]
  rel = trajectory.relative_to(cams, cams[1])
  np.testing.assert_allclose(rel[1].c2w, np.eye(4), atol=1e-12)
  # Relative poses between cameras are unchanged: inv(c0) @ c2 in both frames.
  np.testing.assert_allclose(np.linalg.inv(rel[0].c2w) @ rel[2].c2w,
                             np.linalg.inv(cams[0].c2w) @ cams[2].c2w, atol=1e-12)
  # A point seen by camera 2 has the same camera coordinates in either frame.
  point = np.array([0.3, -0.2, 1.5, 1.0])
  np.testing.assert_allclose(rel[2].viewmat @ (cams[1].viewmat @ point),
                             cams[2].viewmat @ point, atol=1e-12)


# --- errors -------------------------------------------------------------------------------


def _scaled(s):
  m = _rigid(0)
  m[:3, :3] *= s
  return m


def _reflected():
  m = _rigid(0)
  m[:3, 0] *= -1
  return m


def _nan():
  m = _rigid(0)
  m[1, 3] = np.nan
  return m


def _bad_row():
  m = _rigid(0)
  m[3, 0] = 0.5
  return m


@pytest.mark.parametrize("frames, match", [
    ([], r"transforms.json: \"frames\" is empty"),
    ([{"transform_matrix": _rigid(0).tolist()}, {"file_path": "x.png"}],
     r"transforms.json frame 1: has no transform_matrix"),
    ([{"transform_matrix": _nan().tolist()}], r"frame 0: transform_matrix has NaN or infinite"),
    ([{"transform_matrix": _scaled(1.01).tolist()}],
     r"frame 0: transform_matrix is not rigid: its rotation is off orthonormal by 0.0201"),
    ([{"transform_matrix": _scaled(1.00001).tolist()}], None),  # within the tolerance
    ([{"transform_matrix": _reflected().tolist()}], r"frame 0: transform_matrix is a reflection"),
    ([{"transform_matrix": _bad_row().tolist()}], r"has last row \[0.5, 0.0, 0.0, 1.0\]"),
    ([{"transform_matrix": [[1, 0], [0, 1]]}], r"has shape \(2, 2\); expected a 4x4"),
    ([{"transform_matrix": "eye"}], r"frame 0: transform_matrix is not a matrix of numbers"),
    ([{"transform_matrix": [[1, 0, 0, 0]] * 3 + [[0, 0]]}], r"is not a matrix of numbers"),
    ([{"transform_matrix": _rigid(0).tolist(), "fl_x": "600"}], r"fl_x = '600' is not a number"),
    ([{"transform_matrix": _rigid(0).tolist(), "fl_x": -5.0}], r"must be positive"),
    ([{"transform_matrix": _rigid(0).tolist(), "w": 0}], r"w = 0 must be a whole number"),
    ([{"transform_matrix": _rigid(0).tolist(), "fl_x": float("inf")}], r"fl_x = inf is not"),
])
def test_transforms_errors_name_the_frame(tmp_path, frames, match):
  meta = {"fl_x": 100.0, "cx": 32.0, "cy": 24.0, "w": 64, "h": 48, "frames": frames}
  path = _write(tmp_path / "transforms.json", meta)
  if match is None:
    assert len(trajectory.read_transforms(path)) == 1
    return
  with pytest.raises(UserError, match=match) as e:
    trajectory.read_transforms(path)
  assert str(e.value).startswith(path) and "\n" not in str(e.value)


def test_transforms_missing_intrinsics_and_size(tmp_path):
  path = _write(tmp_path / "t.json", {"w": 64, "h": 48,
                                      "frames": [{"transform_matrix": _rigid(0).tolist()}]})
  with pytest.raises(UserError, match=r"t.json frame 0: has no intrinsics: give fl_x"):
    trajectory.read_transforms(path)
  path = _write(tmp_path / "t.json", {"fl_x": 100.0, "frames": [
      {"file_path": "missing/img", "transform_matrix": _rigid(0).tolist()}]})
  with pytest.raises(UserError, match=r"frame 0: no w and h, and no readable image at "
                     r"file_path 'missing/img'"):
    trajectory.read_transforms(path)


@pytest.mark.parametrize("change, match", [
    (dict(camera_path=[]), r"camera_path.json: \"camera_path\" is empty"),
    (dict(render_width=None), r"camera_path.json: no render_width"),
    (dict(camera_type="fisheye"), r"camera_type 'fisheye' is not supported"),
    (dict(camera_path=[{"fov": 50.0}]), r"camera_path\[0\]: has no camera_to_world"),
    (dict(camera_path=[{"camera_to_world": np.eye(4).flatten().tolist()}]),
     r"camera_path\[0\]: has no fov"),
    (dict(camera_path=[{"camera_to_world": np.eye(4).flatten().tolist(), "fov": 50},
                       {"camera_to_world": _scaled(0.5).flatten().tolist(), "fov": 50}]),
     r"camera_path\[1\]: camera_to_world is not rigid"),
    (dict(camera_path=[{"camera_to_world": np.eye(4).flatten().tolist(), "fov": 190}]),
     r"camera_path\[0\]: fov = 190 must be in \(0, 180\) degrees \(vertical\)"),
    (dict(camera_path=[{"camera_to_world": [1.0] * 15, "fov": 50}]), r"has shape \(15,\)"),
])
def test_camera_path_errors_name_the_entry(tmp_path, change, match):
  meta = _nerfstudio_camera_path([_rigid(0)])
  meta.update(change)
  meta = {k: v for k, v in meta.items() if v is not None}
  with pytest.raises(UserError, match=match) as e:
    trajectory.read_camera_path(_write(tmp_path / "camera_path.json", meta))
  assert "\n" not in str(e.value)


def test_file_errors(tmp_path):
  with pytest.raises(UserError, match=r"trajectory file not found: '.*nope.json'"):
    trajectory.read_trajectory(str(tmp_path / "nope.json"))
  (tmp_path / "bad.json").write_text("{frames: ")
  with pytest.raises(UserError, match=r"cannot read trajectory file .*bad.json: Expecting"):
    trajectory.read_trajectory(str(tmp_path / "bad.json"))
  with pytest.raises(UserError, match=r"neither a Nerfstudio camera_path.json"):
    trajectory.read_trajectory(_write(tmp_path / "other.json", {"cameras": []}))
  with pytest.raises(UserError, match=r"no \"camera_path\" list"):
    trajectory.read_camera_path(_write(tmp_path / "t.json", {"frames": []}))
  with pytest.raises(UserError, match=r"no \"frames\" list"):
    trajectory.read_transforms(_write(tmp_path / "c.json", {"camera_path": []}))
