"""Tests for fd_jax.data.synthetic: the ray-cast procedural room (images + exact depth)."""

import numpy as np
import pytest

from fd_jax.data import synthetic
from fd_jax.splatting import camera as camera_lib

W, H = 160, 90   # small views keep the suite fast.

_FURNITURE = ("cabinet", "bookshelf", "lamp_base", "lamp_shade", "crate", "cube",
              "cube_top", "sofa_base", "sofa_back", "sofa_arm", "table_top", "window_sill",
              "door")
_GROUP = {"sofa_base": "sofa", "sofa_back": "sofa", "sofa_arm": "sofa",
          "lamp_base": "lamp", "lamp_shade": "lamp", "crate": "stack", "cube_top": "stack"}


@pytest.fixture(scope="module")
def room0():
  return synthetic.make_room(0)


@pytest.fixture(scope="module")
def view0(room0):
  cam = synthetic.default_camera(W, H)
  rgb, depth = synthetic.render_view(room0, cam)
  return cam, rgb, depth


def _cam_arrays(cam):
  k = np.array([[float(np.asarray(cam.fx)), 0.0, float(np.asarray(cam.cx))],
                [0.0, float(np.asarray(cam.fy)), float(np.asarray(cam.cy))],
                [0.0, 0.0, 1.0]])
  return k, np.asarray(cam.viewmat, np.float64)


def _unproject(cam, depth):
  """World points [H,W,3] of the pixel centres at the given camera-z depth."""
  k, vm = _cam_arrays(cam)
  h, w = depth.shape
  u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
  pix = np.stack([u, v, np.ones_like(u)], -1)
  x_cam = (pix @ np.linalg.inv(k).T) * depth[..., None]
  r, t = vm[:3, :3], vm[:3, 3]
  return (x_cam - t) @ r     # R^T (x - t), row-vector form.


def _project(cam, pts):
  k, vm = _cam_arrays(cam)
  x_cam = pts @ vm[:3, :3].T + vm[:3, 3]
  z = x_cam[..., 2]
  uv = (x_cam @ k.T)[..., :2] / z[..., None]
  return uv, z


def test_shapes_dtypes_ranges(view0):
  _, rgb, depth = view0
  assert rgb.shape == (H, W, 3) and rgb.dtype == np.float32
  assert depth.shape == (H, W) and depth.dtype == np.float32
  assert np.all(np.isfinite(rgb)) and rgb.min() >= 0.0 and rgb.max() <= 1.0


def test_depth_positive_finite_inside_room(room0, view0):
  _, _, depth = view0
  assert np.all(np.isfinite(depth))
  assert depth.min() > 0.3
  assert depth.max() < float(np.linalg.norm(room0.size))


def test_deterministic_per_seed():
  cam = synthetic.default_camera(96, 54)
  a = synthetic.render_view(synthetic.make_room(3), cam)
  b = synthetic.render_view(synthetic.make_room(3), cam)
  np.testing.assert_array_equal(a[0], b[0])
  np.testing.assert_array_equal(a[1], b[1])


def test_seeds_differ():
  cam = synthetic.default_camera(96, 54)
  imgs = [synthetic.render_view(synthetic.make_room(s), cam)[0] for s in (0, 1, 2)]
  for i in range(3):
    for j in range(i + 1, 3):
      assert np.mean(np.abs(imgs[i] - imgs[j])) > 0.03


def test_room_suite_is_valid():
  """Seeds 0..23 give closed rooms that contain the default camera outside all boxes."""
  cam_pos = np.asarray(synthetic.DEFAULT_CAMERA_POSITION)
  layouts = set()
  for seed in range(24):
    room = synthetic.make_room(seed)
    assert np.all(room.bounds_min < cam_pos) and np.all(cam_pos < room.bounds_max)
    assert np.all(room.box_min < room.box_max)
    assert np.all(room.box_min >= room.bounds_min - 1e-4)
    assert np.all(room.box_max <= room.bounds_max + 1e-4)
    inside = np.all((room.box_min - 0.3 < cam_pos) & (cam_pos < room.box_max + 0.3), axis=1)
    assert not inside.any(), (seed, np.array(room.box_names)[inside])
    # Free-standing furniture does not interpenetrate (parts of one piece may touch).
    names = np.array(room.box_names)
    big = np.flatnonzero(np.isin(names, _FURNITURE))
    for i in big:
      for j in big[big > i]:
        if _GROUP.get(names[i], names[i]) == _GROUP.get(names[j], names[j]):
          continue
        overlap = np.all(room.box_min[i] < room.box_max[j] - 1e-4) and np.all(
            room.box_min[j] < room.box_max[i] - 1e-4)
        assert not overlap, (seed, names[i], names[j])
    layouts.add((room.box_names, tuple(np.round(room.size, 2))))
  assert len(layouts) >= 20


def test_depth_is_camera_z_of_back_wall():
  """A level camera just under the ceiling sees the back wall with nothing in between."""
  for seed in (0, 5):
    room = synthetic.make_room(seed)
    cam_y = room.bounds_min[1] + 0.15     # 15 cm below the ceiling (y points down).
    cam_z = 1.0
    # Premise, from the geometry alone: every box is entirely below or above this height.
    below = room.box_min[:, 1] > cam_y + 0.05
    above = room.box_max[:, 1] < cam_y - 0.05
    assert np.all(below | above)
    cam = synthetic.look_camera((0.0, cam_y, cam_z), width=W, height=H)
    _, depth = synthetic.render_view(room, cam, supersample=1)
    expected = room.bounds_max[2] - cam_z
    row = H // 2
    for u in (W // 2, W // 2 - 40, W // 2 + 40):
      assert depth[row, u] == pytest.approx(expected, abs=1e-3)
    # Off-centre the ray length differs from z by > 1 %, so this really is camera z.
    fx = float(np.asarray(cam.fx))
    assert np.hypot(1.0, 40.5 / fx) > 1.01


def test_depth_is_camera_z_of_side_walls(room0):
  """Looking straight at each side wall (yaw -+90) the centre depth is the wall distance."""
  cam_y = room0.bounds_min[1] + 0.15
  cam_x, cam_z = 0.4, 3.0
  for yaw, wall_x in ((-90.0, room0.bounds_min[0]), (90.0, room0.bounds_max[0])):
    cam = synthetic.look_camera((cam_x, cam_y, cam_z), yaw_deg=yaw, width=W, height=H)
    _, depth = synthetic.render_view(room0, cam, supersample=1)
    assert depth[H // 2, W // 2] == pytest.approx(abs(wall_x - cam_x), abs=1e-3)


def test_depth_does_not_depend_on_supersampling(room0):
  cam = synthetic.default_camera(96, 54)
  d1 = synthetic.render_view(room0, cam, supersample=1)[1]
  d3 = synthetic.render_view(room0, cam, supersample=3)[1]
  np.testing.assert_array_equal(d1, d3)


def test_reprojection_into_yawed_view(room0, view0):
  """Unproject view A with its depth, project into A yawed by 10 deg: colours match."""
  cam_a, rgb_a, depth_a = view0
  cam_b = camera_lib.rotate_yaw(cam_a, 10.0)
  rgb_b, depth_b = synthetic.render_view(room0, cam_b)
  pts = _unproject(cam_a, depth_a)
  uv, z_b = _project(cam_b, pts)
  ui = np.floor(uv[..., 0]).astype(int)
  vi = np.floor(uv[..., 1]).astype(int)
  # Keep points well inside B (nearest-pixel lookup at least 1 px from the border).
  ok = (ui >= 1) & (ui < W - 1) & (vi >= 1) & (vi < H - 1)
  assert ok.mean() > 0.7
  # Yaw toward +x: content straight ahead of A moves to the left half of B.
  assert uv[H // 2, W // 2, 0] < W / 2 - 10
  diff = np.abs(rgb_a[ok] - rgb_b[vi[ok], ui[ok]]).mean(-1)
  assert np.median(diff) < 0.05
  assert np.mean(diff < 0.1) > 0.8
  # Depth agrees too (camera z of B at the reprojected point).
  rel = np.abs(depth_b[vi[ok], ui[ok]] - z_b[ok]) / z_b[ok]
  assert np.mean(rel < 0.02) > 0.9
  # The wrong yaw sign must not match as well.
  cam_wrong = camera_lib.rotate_yaw(cam_a, -10.0)
  uv_w, _ = _project(cam_wrong, pts)
  uw = np.floor(uv_w[..., 0]).astype(int)
  vw = np.floor(uv_w[..., 1]).astype(int)
  okw = ok & (uw >= 0) & (uw < W) & (vw >= 0) & (vw < H)
  diff_w = np.abs(rgb_a[okw] - rgb_b[vw[okw], uw[okw]]).mean(-1)
  assert np.median(diff_w) > 2 * np.median(diff)


def test_render_yaw_views(room0):
  cam = synthetic.default_camera(64, 36)
  views = synthetic.render_yaw_views(room0, cam, [-30, 0, 30], supersample=1)
  assert sorted(views) == [-30.0, 0.0, 30.0]
  rgb, depth = synthetic.render_view(room0, camera_lib.rotate_yaw(cam, 30.0), supersample=1)
  np.testing.assert_array_equal(views[30.0][0], rgb)
  np.testing.assert_array_equal(views[30.0][1], depth)
  assert np.mean(np.abs(views[-30.0][0] - views[30.0][0])) > 0.05


def test_high_frequency_texture(room0):
  cam = synthetic.default_camera(256, 144)
  rgb, _ = synthetic.render_view(room0, cam)
  lum = rgb @ np.array([0.299, 0.587, 0.114], np.float32)
  gx = np.abs(np.diff(lum, axis=1))
  gy = np.abs(np.diff(lum, axis=0))
  assert gx.mean() > 0.02 and gy.mean() > 0.015
  # Energy is spread over the image, not just a few object edges.
  assert np.mean(gx > 0.02) > 0.2


def test_colourful_not_blank(view0):
  _, rgb, _ = view0
  assert rgb.std() > 0.1
  assert np.all(rgb.max(axis=(0, 1)) - rgb.min(axis=(0, 1)) > 0.6)
  q = (rgb * 15.999).astype(int)
  n_colours = len(np.unique(q[..., 0] * 256 + q[..., 1] * 16 + q[..., 2]))
  assert n_colours > 200
  sat = rgb.max(-1) - rgb.min(-1)
  assert np.mean(sat > 0.2) > 0.15


def test_yawed_views_show_side_walls(room0):
  """At +-30 deg the side walls (and what hangs on them) fill part of the image."""
  cam = synthetic.default_camera(96, 54)
  for yaw in (-30.0, 30.0, -45.0, 45.0):
    cam_y = camera_lib.rotate_yaw(cam, yaw)
    rgb, depth = synthetic.render_view(room0, cam_y, supersample=1)
    pts = _unproject(cam_y, depth)
    wall_x = room0.bounds_min[0] if yaw < 0 else room0.bounds_max[0]
    near_wall = np.abs(pts[..., 0] - wall_x) < 0.6     # wall and things against it.
    assert near_wall.mean() > 0.25
    assert rgb[near_wall].std() > 0.08


def test_describe_names_the_floor_and_the_furniture_of_each_room():
  captions = {s: synthetic.describe(synthetic.make_room(s)) for s in range(100, 120)}
  assert captions[100] == synthetic.describe(synthetic.make_room(100))  # pure
  assert len(set(captions.values())) > 5  # rooms differ, so do their captions
  for s, text in captions.items():
    room = synthetic.make_room(s)
    assert text.startswith("A living room with a ") and text.endswith(".")
    assert ("a sofa" in text) == ("sofa_base" in room.box_names)
    assert ("a bookshelf" in text) == ("bookshelf" in room.box_names)


def test_suite_writer_renders_only_the_requested_scenes_but_captions_all(tmp_path):
  import json  # pylint: disable=g-import-not-at-top

  from fd_jax.data import replica  # pylint: disable=g-import-not-at-top
  ids = replica.write_synthetic_suite(str(tmp_path), [3, 4], width=48, height=27,
                                      supersample=1, only=[4])
  assert ids == ["3", "4"] and replica.scenes(str(tmp_path)) == ["4"]
  mapping = json.loads((tmp_path / "input" / "image_prompt_mapping.json").read_text())
  assert mapping == {f"{s}_4.jpg": synthetic.describe(synthetic.make_room(s)) for s in (3, 4)}
