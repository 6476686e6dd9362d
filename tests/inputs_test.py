"""Tests for fd_jax.data.inputs (preprocessing, intrinsics, load_input) and the Replica-20 reader."""

import dataclasses
import math
import os
import shutil

import cv2
import numpy as np
import pytest
from PIL import Image

from configs import default
from fd_jax.completion import schedule
from fd_jax.data import inputs, replica, synthetic
from fd_jax.errors import UserError
from fd_jax.splatting import camera

SUITE_W, SUITE_H = 160, 96


def _project(cam, points):
  """Continuous pixel coordinates [N, 2] of camera-space points (float64)."""
  fx, fy, cx, cy = (float(getattr(cam, k)) for k in ("fx", "fy", "cx", "cy"))
  return np.stack([fx * points[:, 0] / points[:, 2] + cx,
                   fy * points[:, 1] / points[:, 2] + cy], -1)


def _points(n=40, seed=0):
  rng = np.random.default_rng(seed)
  z = rng.uniform(1.0, 6.0, n)
  return np.stack([rng.uniform(-0.6, 0.6, n) * z, rng.uniform(-0.4, 0.4, n) * z, z], -1)


def _blob(h, w, u0, v0, sigma):
  """A Gaussian spot centred at continuous (u0, v0); pixel (u, v) has centre (u+.5, v+.5)."""
  v, u = np.mgrid[0:h, 0:w] + 0.5
  g = np.exp(-((u - u0) ** 2 + (v - v0) ** 2) / (2 * sigma**2)).astype(np.float32)
  return np.repeat(g[..., None], 3, -1)


def _centroid(image):
  g = image[..., 0].astype(np.float64)
  v, u = np.mgrid[0:g.shape[0], 0:g.shape[1]] + 0.5
  return np.array([np.sum(g * u), np.sum(g * v)]) / np.sum(g)


def _block_mean(image, k):
  h, w = image.shape[:2]
  return image.reshape(h // k, k, w // k, k, *image.shape[2:]).mean(axis=(1, 3))


# --- preprocess -----------------------------------------------------------------------

H0, W0 = 130, 200  # Crops to 128 x 192 at multiples of 64: top 1, left 4.
CAM0 = dict(fx=120.0, fy=110.0, cx=97.3, cy=61.8, width=W0, height=H0)


@pytest.mark.parametrize("width, height", [(80, 48), (96, 64), (192, 128), (300, 160)])
def test_preprocess_intrinsics_follow_the_crop_and_resize(width, height):
  cam = camera.make_camera(**CAM0)
  image = np.zeros((H0, W0, 3), np.float32)
  img, depth, cam_p = inputs.preprocess(image, None, cam, crop_multiple=64, width=width,
                                        height=height)
  assert img.shape == (height, width, 3) and depth is None
  assert (cam_p.width, cam_p.height) == (width, height)
  pts = _points()
  u0 = _project(cam, pts)
  want = np.stack([(u0[:, 0] - 4) * width / 192, (u0[:, 1] - 1) * height / 128], -1)
  np.testing.assert_allclose(_project(cam_p, pts), want, rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("width, height", [(80, 48), (96, 64), (300, 160)])
def test_preprocess_image_content_moves_with_the_intrinsics(width, height):
  """A spot's centroid lands where the processed camera says its pixel went."""
  u0, v0 = 101.3, 70.6
  image = _blob(H0, W0, u0, v0, sigma=6.0)
  img, _, _ = inputs.preprocess(image, None, camera.make_camera(**CAM0), crop_multiple=64,
                                width=width, height=height)
  want = np.array([(u0 - 4) * width / 192, (v0 - 1) * height / 128])
  np.testing.assert_allclose(_centroid(img), want, atol=0.05)


def test_preprocess_exact_crop_and_block_average():
  rng = np.random.default_rng(1)
  image = rng.uniform(size=(H0, W0, 3)).astype(np.float32)
  depth = rng.uniform(1.0, 5.0, (H0, W0)).astype(np.float32)
  cam = camera.make_camera(**CAM0)
  img, dep, _ = inputs.preprocess(image, depth, cam, crop_multiple=64, width=192, height=128)
  np.testing.assert_array_equal(img, image[1:129, 4:196])  # No resize: the centre crop.
  np.testing.assert_array_equal(dep, depth[1:129, 4:196])
  img, dep, _ = inputs.preprocess(image, depth, cam, crop_multiple=64, width=96, height=64)
  np.testing.assert_allclose(img, _block_mean(image[1:129, 4:196], 2), atol=1e-6)
  # Depth is resized by nearest neighbour: every value comes from its 2 x 2 block.
  blocks = depth[1:129, 4:196].reshape(64, 2, 96, 2).transpose(0, 2, 1, 3).reshape(64, 96, 4)
  assert dep.shape == (64, 96)
  assert np.all(np.any(blocks == dep[..., None], axis=-1))


def test_preprocess_small_side_is_not_cropped_and_values_are_clipped():
  image = np.full((40, 150, 3), 1.5, np.float32)  # 40 < 64: that side stays whole.
  cam = camera.make_camera(fx=50.0, fy=50.0, cx=75.0, cy=20.0, width=150, height=40)
  img, _, cam_p = inputs.preprocess(image, None, cam, crop_multiple=64, width=128, height=40)
  assert img.shape == (40, 128, 3)
  assert float(cam_p.cx) == pytest.approx(75.0 - 11) and float(cam_p.cy) == pytest.approx(20.0)
  np.testing.assert_array_equal(img, 1.0)
  assert img.dtype == np.float32


# --- validate_depth -------------------------------------------------------------------


def test_validate_depth():
  good = np.full((4, 5), 2.0, np.float64)
  out = inputs.validate_depth(good, (4, 5), "depth d.npy")
  assert out.dtype == np.float32
  np.testing.assert_array_equal(out, good)
  with pytest.raises(UserError, match=r"depth d.npy has shape \(4, 5\) but the image is \(5, 4\)"):
    inputs.validate_depth(good, (5, 4), "depth d.npy")
  for bad in (np.nan, np.inf, -np.inf, 0.0, -1.0):
    d = good.copy()
    d[1, 2] = bad
    d[3, 4] = bad
    with pytest.raises(UserError, match="has 2 NaN, infinite, zero or negative"):
      inputs.validate_depth(d, (4, 5), "depth")


# --- load_input: an image file --------------------------------------------------------


@pytest.fixture()
def image_files(tmp_path):
  """A 200 x 130 RGB PNG and a matching .npy depth."""
  rng = np.random.default_rng(2)
  rgb = rng.integers(0, 256, (H0, W0, 3), dtype=np.uint8)
  depth = rng.uniform(1.0, 5.0, (H0, W0)).astype(np.float32)
  image_path, depth_path = str(tmp_path / "room.png"), str(tmp_path / "room.npy")
  Image.fromarray(rgb).save(image_path)
  np.save(depth_path, depth)
  return image_path, depth_path, rgb, depth


def _image_config(image_path, depth_path="", **intrinsics):
  c = default.get_config()
  c.input.image, c.input.depth = image_path, depth_path
  c.input.crop_multiple, c.input.width, c.input.height = 64, 96, 64
  for k, v in intrinsics.items():
    setattr(c.input, k, v)
  return c


def test_load_input_image_depth_and_intrinsics(image_files):
  image_path, depth_path, rgb, depth = image_files
  c = _image_config(image_path, depth_path, fx=120.0, fy=110.0, cx=97.3, cy=61.8)
  view = inputs.load_input(c.input, [schedule.Pose.yaw(0.0), schedule.Pose.yaw(10.0)])
  np.testing.assert_allclose(view.image, _block_mean(rgb[1:129, 4:196] / 255.0, 2), atol=1e-6)
  assert view.depth.shape == (64, 96) and view.depth.dtype == np.float32
  assert np.all(np.isin(view.depth, depth[1:129, 4:196]))
  cam = view.camera
  assert (cam.width, cam.height) == (96, 64)
  np.testing.assert_allclose([float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy)],
                             [60.0, 55.0, (97.3 - 4) / 2, (61.8 - 1) / 2], rtol=1e-6)
  np.testing.assert_array_equal(np.asarray(cam.viewmat), np.eye(4))
  assert view.name == image_path and view.ground_truth == {}
  assert (view.intrinsics_source, view.intrinsics_detail) == ("config", "input.fx/fy")


def test_load_input_hfov_and_default_intrinsics(image_files, capsys):
  image_path = image_files[0]
  view = inputs.load_input(_image_config(image_path, hfov_deg=90.0).input, [])
  # fx from the ORIGINAL width (200 px at 90 degrees: 100 px), then halved by the resize.
  assert float(view.camera.fx) == pytest.approx(50.0, rel=1e-6)
  assert float(view.camera.fy) == pytest.approx(50.0, rel=1e-6)
  assert float(view.camera.cx) == pytest.approx((100.0 - 4) / 2, rel=1e-6)
  assert float(view.camera.cy) == pytest.approx((65.0 - 1) / 2, rel=1e-6)
  assert view.depth is None
  assert (view.intrinsics_source, view.intrinsics_detail) == ("config", "input.hfov_deg 90")
  view = inputs.load_input(_image_config(image_path).input, [])
  assert "none in the image's EXIF; assuming a 60 degree horizontal FOV" in (
      capsys.readouterr().out)
  assert float(view.camera.fx) == pytest.approx(0.5 * 100.0 / math.tan(math.radians(30)),
                                                rel=1e-6)
  assert view.intrinsics_source == "default"


@pytest.mark.parametrize("intrinsics, match", [
    (dict(fx=120.0, hfov_deg=60.0), "either input.fx/fy or input.hfov_deg"),
    (dict(fx=120.0, cx=250.0), "principal point inside"),
    (dict(fx=120.0, cy=131.0), "principal point inside"),
    (dict(fx=-120.0), "need fx, fy > 0"),
    (dict(fx=120.0, fy=-1.0), "need fx, fy > 0"),
    (dict(fx=5.0), "over 170 degrees"),
    (dict(hfov_deg=200.0), "horizontal FOV"),
])
def test_load_input_intrinsics_errors(image_files, intrinsics, match):
  with pytest.raises(ValueError, match=match):
    inputs.load_input(_image_config(image_files[0], **intrinsics).input, [])


def test_load_input_image_errors(image_files, tmp_path):
  image_path, depth_path, _, _ = image_files
  bad_depth = str(tmp_path / "small.npy")
  np.save(bad_depth, np.ones((10, 10), np.float32))
  with pytest.raises(UserError, match="must match"):
    inputs.load_input(_image_config(image_path, bad_depth, fx=100.0).input, [])
  zero_depth = str(tmp_path / "zero.npy")
  np.save(zero_depth, np.zeros((H0, W0), np.float32))
  with pytest.raises(UserError, match="zero or negative"):
    inputs.load_input(_image_config(image_path, zero_depth, fx=100.0).input, [])
  with pytest.raises(UserError, match="without input.image"):
    inputs.load_input(_image_config("", depth_path).input, [])
  with pytest.raises(UserError, match="not found"):
    inputs.load_input(_image_config(str(tmp_path / "missing.png")).input, [])


# --- the Replica-20 reader ------------------------------------------------------------


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
  root = str(tmp_path_factory.mktemp("replica20"))
  ids = replica.write_synthetic_suite(root, [0], width=SUITE_W, height=SUITE_H, supersample=1)
  assert ids == ["0"]
  return root


@pytest.fixture()
def suite_copy(suite, tmp_path):
  root = str(tmp_path / "copy")
  shutil.copytree(suite, root)
  return root


def _dataset_config(root, scene="0", preset="ascending", backward=0.2):
  c = default.get_config()
  c.input.dataset, c.input.scene = root, scene
  # 160 x 96 crops to 128 x 64 (left 16, top 16); halve it.
  c.input.crop_multiple, c.input.width, c.input.height = 64, 64, 32
  c.schedule.preset, c.schedule.backward = preset, backward
  return c


def _load(c):
  poses = schedule.evaluation_poses(schedule.poses_from_config(c.schedule))
  return inputs.load_input(c.input, poses), poses


def _read_rgb(path):
  """RGB in [0, 1] through cv2's decoder (JPEG decoders may differ by a level)."""
  return cv2.imread(path, cv2.IMREAD_COLOR)[..., ::-1].astype(np.float32) / 255.0


def test_replica_layout_of_the_synthetic_suite(suite):
  assert replica.scenes(suite) == ["0"]
  p = replica.paths(suite, "0")
  assert os.path.isfile(p["input"]) and os.path.isfile(p["depth"])
  assert sorted(p["gt"]) == sorted(replica.ANGLES)
  for a, path in p["gt"].items():
    assert path.endswith(os.path.join("gt", f"{int(a)}", f"0_{int(a) // 10 + 4}.jpg"))
    assert Image.open(path).size == (SUITE_W, SUITE_H)
  assert replica.scenes(os.path.dirname(suite)) == []


def test_load_replica_scene_with_ground_truth(suite):
  c = _dataset_config(suite)
  view, poses = _load(c)
  p = replica.paths(suite, "0")
  np.testing.assert_allclose(view.image, _block_mean(_read_rgb(p["input"])[16:80, 16:144], 2),
                             atol=1e-5)
  assert view.name == "0_4.jpg"
  # Ground truth at the input and every Replica angle, none for the backward pose.
  assert set(view.ground_truth) == {schedule.Pose.yaw(a) for a in (0.0,) + replica.ANGLES}
  assert schedule.Pose.yaw(0.0).backward(0.2) in poses
  np.testing.assert_array_equal(view.ground_truth[schedule.Pose.yaw(0.0)], view.image)
  for a in replica.ANGLES:
    gt = view.ground_truth[schedule.Pose.yaw(a)]
    assert gt.shape == view.image.shape == (32, 64, 3)
    want = _block_mean(_read_rgb(p["gt"][a])[16:80, 16:144], 2)
    np.testing.assert_allclose(gt, want, atol=1e-5)
    assert np.abs(gt - view.image).mean() > 0.01  # A different view, not the input.
  # The suite's exact depth, resized by nearest neighbour.
  depth = np.load(p["depth"])
  assert view.depth.shape == (32, 64)
  assert np.all(np.isin(view.depth, depth[16:80, 16:144]))


def test_load_replica_scene_scales_the_replica_intrinsics(suite, capsys):
  view, _ = _load(_dataset_config(suite))
  assert "scaling the Replica intrinsics" in capsys.readouterr().out
  sx, sy = SUITE_W / 1200, SUITE_H / 680
  want = [600 * sx / 2, 600 * sy / 2, (600 * sx - 16) / 2, (340 * sy - 16) / 2]
  cam = view.camera
  np.testing.assert_allclose([float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy)],
                             want, rtol=1e-6)
  assert (cam.width, cam.height) == (64, 32)
  assert view.intrinsics_source == "dataset"


def test_load_replica_scene_with_given_intrinsics(suite):
  c = _dataset_config(suite)
  c.input.fx = 80.0
  view, _ = _load(c)
  np.testing.assert_allclose([float(view.camera.fx), float(view.camera.fy)], [40.0, 40.0],
                             rtol=1e-6)


def test_replica_reader_recovers_the_synthetic_suite_camera(suite):
  # The suite renders with the Replica intrinsics scaled per axis to its size; the
  # reader must read back exactly those (then halved by the 64x32 working size).
  view, _ = _load(_dataset_config(suite))
  assert float(view.camera.fx) == pytest.approx(600 * SUITE_W / 1200 / 2, rel=1e-4)
  assert float(view.camera.fy) == pytest.approx(600 * SUITE_H / 680 / 2, rel=1e-4)
  # And the depth the suite stored is the z of that camera: a ray through the image
  # centre of the suite camera hits the stored depth (the reader's view agrees).
  cam = dataclasses.replace(
      synthetic.default_camera(width=SUITE_W, height=SUITE_H),
      fx=np.float32(600 * SUITE_W / 1200), fy=np.float32(600 * SUITE_H / 680),
      cx=np.float32(600 * SUITE_W / 1200), cy=np.float32(340 * SUITE_H / 680))
  _, depth = synthetic.render_view(synthetic.make_room(0), cam, supersample=1)
  stored = np.load(os.path.join(suite, "depth", "0_4.npy"))
  np.testing.assert_allclose(stored, depth, rtol=1e-5)


def test_load_replica_scene_only_has_ground_truth_at_replica_angles(suite):
  c = _dataset_config(suite, preset="", backward=0.0)
  c.schedule.angles = (5.0, -10.0)
  view, _ = _load(c)
  assert set(view.ground_truth) == {schedule.Pose.yaw(0.0), schedule.Pose.yaw(-10.0)}


def test_replica_scene_errors(suite):
  with pytest.raises(UserError, match="needs --config.input.scene=ID.* has scenes 0"):
    _load(_dataset_config(suite, scene=""))
  with pytest.raises(UserError, match="scene '7' not found.*scenes here: 0"):
    _load(_dataset_config(suite, scene="7"))
  c = _dataset_config(suite)
  c.input.image = replica.paths(suite, "0")["input"]
  with pytest.raises(UserError, match="either input.image or input.dataset"):
    _load(c)


def test_replica_dataset_must_be_a_folder_in_the_layout(suite, tmp_path):
  with pytest.raises(UserError, match="is not a folder"):
    _load(_dataset_config(str(tmp_path / "missing")))
  with pytest.raises(UserError, match="is not a folder"):
    _load(_dataset_config(replica.paths(suite, "0")["input"]))
  with pytest.raises(UserError, match="not in the Replica-20 layout"):
    _load(_dataset_config(str(tmp_path)))


def test_replica_missing_ground_truth_file(suite_copy):
  os.remove(replica.paths(suite_copy, "0")["gt"][20.0])
  with pytest.raises(UserError, match=r"ground-truth view missing: .*0_6\.jpg"):
    _load(_dataset_config(suite_copy))
  # Not asked for: no error.
  c = _dataset_config(suite_copy, preset="published_script")
  view, _ = _load(c)
  assert set(view.ground_truth) == {schedule.Pose.yaw(a) for a in (-10.0, 0.0, 10.0)}


def test_replica_ground_truth_of_the_wrong_size(suite_copy):
  path = replica.paths(suite_copy, "0")["gt"][-30.0]
  Image.fromarray(np.zeros((SUITE_H // 2, SUITE_W // 2, 3), np.uint8)).save(path, format="JPEG")
  with pytest.raises(UserError, match=r"is 80x48 but the input is 160x96"):
    _load(_dataset_config(suite_copy))


def test_replica_without_gt_folder(suite_copy, capsys):
  shutil.rmtree(os.path.join(suite_copy, "gt"))
  view, _ = _load(_dataset_config(suite_copy))
  assert set(view.ground_truth) == {schedule.Pose.yaw(0.0)}
  assert "no gt/ folder" in capsys.readouterr().out


def test_replica_depth_of_the_wrong_size(suite_copy):
  np.save(replica.paths(suite_copy, "0")["depth"], np.ones((10, 10), np.float32))
  with pytest.raises(UserError, match="must match"):
    _load(_dataset_config(suite_copy))
  os.remove(replica.paths(suite_copy, "0")["depth"])
  view, _ = _load(_dataset_config(suite_copy))  # The depth file is optional.
  assert view.depth is None



# --- validation: sizes, aspect, depth values ------------------------------------------


def _save_rgb(path, w, h):
  Image.fromarray(np.random.default_rng(4).integers(0, 256, (h, w, 3), np.uint8)).save(path)
  return str(path)


def test_a_tiny_image_is_refused(tmp_path):
  path = _save_rgb(tmp_path / "dot.png", 1, 1)
  with pytest.raises(UserError, match=r"dot.png is 1x1; images must be at least 32 px a side"):
    inputs.load_input(_image_config(path).input, [])
  path = _save_rgb(tmp_path / "strip.png", 200, 31)
  with pytest.raises(UserError, match="200x31"):
    inputs.load_input(_image_config(path).input, [])


@pytest.mark.parametrize("width, height", [(7, 64), (0, 12), (96, 31)])
def test_a_tiny_working_size_is_refused(image_files, width, height):
  c = _image_config(image_files[0])
  c.input.width, c.input.height = width, height
  with pytest.raises(UserError, match=r"input\.(width|height)=\d+: the working size must be "
                     r"0 \(the image's own\) or at least 32 px"):
    inputs.load_input(c.input, [])
  c = default.get_config()  # the synthetic room too
  c.input.width = width if width < 32 else 64
  c.input.height = height if height < 32 else 64
  with pytest.raises(UserError, match="at least 32 px"):
    inputs.load_input(c.input, [])


def test_an_aspect_change_beyond_the_limit_is_refused_unless_asked_for(tmp_path):
  path = _save_rgb(tmp_path / "pano.png", 10000, 40)
  c = _image_config(path)
  c.input.crop_multiple = 1
  with pytest.raises(UserError, match=r"pano.png is 10000x40 .*stretch it 166.67x, over the 1.5x "
                     "limit.*allow_aspect_change"):
    inputs.load_input(c.input, [])
  with c.unlocked():
    c.input.allow_aspect_change = True
  view = inputs.load_input(c.input, [])
  assert view.image.shape == (64, 96, 3)
  # Within the limit: 200x130 cropped to 192x128 (1.5) -> 128x64 (2.0) is 1.33x.
  c = _image_config(_save_rgb(tmp_path / "ok.png", 200, 130))
  c.input.width, c.input.height = 128, 64
  assert inputs.load_input(c.input, []).image.shape == (64, 128, 3)


def test_the_default_working_size_is_the_image_own(tmp_path, capsys):
  """width = height = 0: the photo's own size (no crop), capped by max_side with a note."""
  c = default.get_config()
  c.input.image = _save_rgb(tmp_path / "photo.png", 1200, 680)
  view = inputs.load_input(c.input, [])
  assert view.image.shape == (680, 1200, 3)
  assert (view.camera.width, view.camera.height) == (1200, 680)
  assert "max_side" not in capsys.readouterr().out
  c.input.max_side = 600
  view = inputs.load_input(c.input, [])
  assert view.image.shape == (340, 600, 3)
  assert float(view.camera.fx) == pytest.approx(
      camera.fx_from_hfov(60.0, 1200) / 2, rel=1e-6)  # intrinsics follow the resize
  assert "the 1200x680 input is worked on at 600x340 (input.max_side=600" in (
      capsys.readouterr().out)


@pytest.mark.parametrize("width, height, crop, expect", [
    (0, 0, 1, (200, 130)), (0, 0, 64, (192, 128)), (100, 0, 1, (100, 65)),
    (0, 65, 1, (100, 65)), (96, 64, 1, (96, 64))])
def test_working_size_follows_the_given_side(width, height, crop, expect):
  c = default.get_config().input
  c.width, c.height, c.crop_multiple = width, height, crop
  assert inputs.working_size(c, (200, 130)) == expect


def test_the_synthetic_room_is_rendered_at_its_own_size():
  c = default.get_config().input
  c.synthetic_width, c.synthetic_height = 96, 54
  view = inputs.load_input(c, [])
  assert view.image.shape == (54, 96, 3)
  assert (view.intrinsics_source, view.intrinsics_detail) == (
      "synthetic", "the room's 70 degree camera")


def test_check_aspect_change_uses_the_cropped_size():
  c = default.get_config().input
  c.width, c.height, c.crop_multiple = 128, 72, 64
  inputs.check_aspect_change((1200, 680), c, "x")  # 1152x640 -> 128x72: 1.01x
  c.crop_multiple = 1
  inputs.check_aspect_change((1200, 680), c, "x")
  with pytest.raises(UserError, match="1.78x"):
    inputs.check_aspect_change((680, 680), c, "x")


@pytest.mark.parametrize("depth, match", [
    (np.ones((H0, W0), bool), "is boolean"),
    (np.full((H0, W0), 2 + 1j, np.complex128), "is complex"),
    (np.full((H0, W0), 3000, np.int32), "looks like millimetres"),
    (np.full((1, 1), 2.0, np.float32), r"has shape \(1, 1\) but the image is \(130, 200\) "
     r"\(1x1: under 32 px a side"),
])
def test_load_input_depth_problems_are_named(image_files, tmp_path, depth, match):
  path = str(tmp_path / "bad.npy")
  np.save(path, depth)
  with pytest.raises(UserError, match=match):
    inputs.load_input(_image_config(image_files[0], path, fx=100.0).input, [])


def test_load_input_text_named_npy_is_not_called_pickled(image_files, tmp_path):
  path = tmp_path / "notes.npy"
  path.write_text("depth in metres, see the paper")
  with pytest.raises(UserError, match="not a NumPy .npy file") as e:
    inputs.load_input(_image_config(image_files[0], str(path), fx=100.0).input, [])
  assert "pickle" not in str(e.value)


def test_load_input_truncated_jpeg_is_refused(tmp_path):
  good = tmp_path / "good.jpg"
  Image.fromarray(np.random.default_rng(5).integers(0, 256, (H0, W0, 3), np.uint8)).save(good)
  data = good.read_bytes()
  (tmp_path / "cut.jpg").write_bytes(data[:len(data) * 2 // 3])
  with pytest.raises(UserError, match=r"cut.jpg is truncated or corrupt JPEG data"):
    inputs.load_input(_image_config(str(tmp_path / "cut.jpg")).input, [])


# --- intrinsics from EXIF ---------------------------------------------------------------

FOCAL_35MM, FOCAL, FOCAL_PLANE_X_RES, FOCAL_PLANE_UNIT, EXIF_IMAGE_WIDTH = (
    41989, 37386, 41486, 41488, 40962)


def _jpeg(path, width, height, tags=None, *, in_ifd0=False):
  """A random JPEG with `tags` {EXIF tag: value} in the Exif sub-IFD (or IFD0)."""
  rgb = np.random.default_rng(6).integers(0, 256, (height, width, 3), np.uint8)
  exif = Image.Exif()
  exif[271] = "fd_jax test"  # Make, so that the file always has an EXIF block
  if in_ifd0:
    for tag, value in (tags or {}).items():
      exif[tag] = value
  elif tags:  # assigned as a dict: Pillow 10.0 (the floor) drops edits of get_ifd()'s dict
    exif[0x8769] = dict(tags)
  Image.fromarray(rgb).save(path, format="JPEG", exif=exif)
  return str(path)


def _exif_view(path, **fields):
  c = _image_config(path)  # 64-crop to 192x128 (of 200x130), halved to 96x64
  for k, v in fields.items():
    setattr(c.input, k, v)
  return inputs.load_input(c.input, [])


def test_exif_35mm_equivalent_sets_the_focal_length(tmp_path, capsys):
  path = _jpeg(tmp_path / "photo.jpg", W0, H0, {FOCAL_35MM: 24})
  view = _exif_view(path)
  # 36 mm across the 200 px width at 24 mm: hfov 2 atan(18 / 24); fx then halved.
  want = camera.fx_from_hfov(math.degrees(2 * math.atan(18 / 24)), W0) / 2
  assert float(view.camera.fx) == pytest.approx(want, rel=1e-6)
  assert float(view.camera.fy) == pytest.approx(want, rel=1e-6)
  assert float(view.camera.cx) == pytest.approx((100.0 - 4) / 2, rel=1e-6)
  assert (view.intrinsics_source, view.intrinsics_detail) == (
      "exif_35mm", "FocalLengthIn35mmFilm 24 mm")
  out = capsys.readouterr().out
  assert f"intrinsics from the EXIF of {path}: FocalLengthIn35mmFilm 24 mm" in out
  assert "73.7 degree horizontal FOV" in out and "assuming" not in out
  # Tags that a writer put in IFD0 instead of the Exif sub-IFD are read too.
  path = _jpeg(tmp_path / "ifd0.jpg", W0, H0, {FOCAL_35MM: 24}, in_ifd0=True)
  assert float(_exif_view(path).camera.fx) == pytest.approx(want, rel=1e-6)


def test_exif_35mm_spans_the_longer_side_of_a_portrait_photo(tmp_path):
  path = _jpeg(tmp_path / "portrait.jpg", 130, 200, {FOCAL_35MM: 30})
  view = _exif_view(path, width=0, height=0, crop_multiple=1)
  assert view.image.shape == (200, 130, 3)
  assert float(view.camera.fx) == pytest.approx(30 * 200 / 36, rel=1e-6)


def test_exif_focal_length_with_the_sensor_size(tmp_path):
  # 100 px per mm on the sensor (1000 per cm) for a 400 px wide original: 50 px per mm
  # at the file's 200 px, so 4.25 mm is 212.5 px (halved by the resize).
  tags = {FOCAL: 4.25, FOCAL_PLANE_X_RES: 1000.0, FOCAL_PLANE_UNIT: 3, EXIF_IMAGE_WIDTH: 400}
  view = _exif_view(_jpeg(tmp_path / "a.jpg", W0, H0, tags))
  assert float(view.camera.fx) == pytest.approx(212.5 / 2, rel=1e-6)
  assert view.intrinsics_source == "exif_focal_sensor"
  assert view.intrinsics_detail == ("FocalLength 4.25 mm, sensor width 4 mm from "
                                    "FocalPlaneXResolution")
  # Inches are the default unit; without ExifImageWidth the file's width is meant.
  tags = {FOCAL: 5.0, FOCAL_PLANE_X_RES: 2540.0}
  view = _exif_view(_jpeg(tmp_path / "b.jpg", W0, H0, tags))
  assert float(view.camera.fx) == pytest.approx(5.0 * 100 / 2, rel=1e-6)
  # A sensor width from the config wins over the 35 mm equivalent.
  path = _jpeg(tmp_path / "c.jpg", W0, H0, {FOCAL: 4.0, FOCAL_35MM: 24})
  view = _exif_view(path, sensor_width_mm=6.4)
  assert float(view.camera.fx) == pytest.approx(4.0 * 200 / 6.4 / 2, rel=1e-6)
  assert view.intrinsics_detail == "FocalLength 4 mm, input.sensor_width_mm 6.4"
  assert _exif_view(path).intrinsics_source == "exif_35mm"


@pytest.mark.parametrize("tags", [
    None,  # no focal tags at all
    {FOCAL: 4.25},  # a focal length without a sensor size
    {FOCAL_35MM: 0},  # 0 = unknown
    {FOCAL: (425, 0), FOCAL_PLANE_X_RES: 1000.0},  # a rational with zero denominator
])
def test_exif_without_usable_focal_tags_falls_back_to_the_default(tmp_path, capsys, tags):
  view = _exif_view(_jpeg(tmp_path / "p.jpg", W0, H0, tags))
  assert view.intrinsics_source == "default"
  assert view.intrinsics_detail == "input.default_hfov_deg 60"
  assert float(view.camera.fx) == pytest.approx(camera.fx_from_hfov(60.0, W0) / 2, rel=1e-6)
  assert "none in the image's EXIF; assuming a 60 degree" in capsys.readouterr().out


def test_exif_is_ignored_when_configured_or_implausible(tmp_path, capsys):
  path = _jpeg(tmp_path / "p.jpg", W0, H0, {FOCAL_35MM: 24})
  view = _exif_view(path, fx=120.0)
  assert (view.intrinsics_source, float(view.camera.fx)) == ("config", 60.0)
  assert _exif_view(path, hfov_deg=90.0).intrinsics_source == "config"
  view = _exif_view(path, exif=False, default_hfov_deg=50.0)
  assert view.intrinsics_source == "default"
  assert float(view.camera.fx) == pytest.approx(camera.fx_from_hfov(50.0, W0) / 2, rel=1e-6)
  assert "no intrinsics given; assuming a 50 degree" in capsys.readouterr().out
  # A 1 mm equivalent would be a 174 degree view: not a pinhole photo, so not believed.
  view = _exif_view(_jpeg(tmp_path / "q.jpg", W0, H0, {FOCAL_35MM: 1}))
  assert view.intrinsics_source == "default"
  assert "ignoring the EXIF of" in capsys.readouterr().out


@pytest.mark.parametrize("fields, match", [
    (dict(sensor_width_mm=-1.0), r"input.sensor_width_mm=-1.0 must be 0 \(unset\)"),
    (dict(default_hfov_deg=0.0), r"input.default_hfov_deg=0 must be in \(0, 170\] degrees"),
    (dict(default_hfov_deg=175.0), r"input.default_hfov_deg=175"),
])
def test_intrinsics_config_errors(tmp_path, fields, match):
  with pytest.raises(UserError, match=match):
    _exif_view(_jpeg(tmp_path / "p.jpg", W0, H0), **fields)
