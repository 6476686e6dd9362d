"""Tests of fd_jax.completion.flash3d (network, predictor) and the numpy side of flash3d_checkpoint.

Agreement with an independent torch implementation of the published network (and the
converter on official key names) is in convert_flash3d_test.py.
"""

import dataclasses
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs import default
from fd_jax.completion import flash3d, flash3d_checkpoint, merge
from fd_jax.completion import predictor as predictor_lib
from fd_jax.errors import UserError
from fd_jax.splatting import camera as camera_lib
from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import sh as sh_lib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
H, W, PAD = 40, 72, 4  # -> 48x80 with the border -> 64x96 for the network
# 72 + 8 = 80 -> 96: 16 extra columns, 8 per side; 40 + 8 = 48 -> 64 likewise.
LEFT = TOP = 4 + 8


@pytest.fixture(scope="module")
def params():
  return flash3d.init_params(jax.random.PRNGKey(0))


@pytest.fixture(scope="module")
def predictor(params):
  return flash3d.Flash3DPredictor(params, pad=PAD)


@pytest.fixture(scope="module")
def forward():
  return jax.jit(flash3d.forward)


def _inputs(seed=0, h=H, w=W):
  rng = np.random.default_rng(seed)
  image = rng.uniform(size=(h, w, 3)).astype(np.float32)
  depth = rng.uniform(1.0, 5.0, size=(h, w)).astype(np.float32)
  cam = camera_lib.make_camera(fx=60.0, fy=62.0, cx=w / 2 + 1.3, cy=h / 2 - 0.7, width=w,
                               height=h)
  return image, depth, cam


def test_parameter_count_of_the_published_architecture(params):
  # ResNet-50 without its classifier: 25,557,032 - 2,049,000 = 23,508,032, plus the
  # 4th input channel (64*7*7) and the bias of the replaced conv1 (64).
  encoder = 23_508_032 + 64 * 7 * 7 + 64
  conv3 = lambda cin, cout: 9 * cin * cout + cout
  trunk = lambda w: sum(
      conv3(2048 if s == 4 else w[s + 1], w[s])
      + conv3(w[s] + ((64, 256, 512, 1024)[s - 1] if s else 0), w[s]) for s in range(5))
  gauss = trunk((32, 32, 64, 128, 256)) + 32 * 23 + 23
  depth = trunk((16, 32, 64, 128, 256)) + conv3(16, 1)
  assert (encoder, gauss, depth) == (23_511_232, 9_024_247, 9_012_081)
  assert flash3d.num_params(params) == encoder + 2 * gauss + depth == 50_571_807
  assert flash3d.num_params({"encoder": params["encoder"]}) == encoder
  assert flash3d.num_params({"gauss_0": params["gauss_0"]}) == gauss
  assert flash3d.num_params({"depth": params["depth"]}) == depth
  one_layer = flash3d.init_params(jax.random.PRNGKey(1), layers=1)
  assert "depth" not in one_layer and flash3d.num_params(one_layer) == encoder + gauss


def test_param_shapes_spot_checks():
  shapes = flash3d.param_shapes(2)
  assert shapes["encoder/conv1/w"] == (7, 7, 4, 64)
  assert shapes["encoder/conv1/b"] == (64,)
  assert shapes["encoder/layer4/0/downsample/conv/w"] == (1, 1, 1024, 2048)
  assert shapes["encoder/layer3/5/conv2/w"] == (3, 3, 256, 256)
  assert shapes["gauss_1/upconv_4_1/w"] == (3, 3, 256 + 1024, 256)
  assert shapes["gauss_1/out/w"] == (1, 1, 32, 23)
  assert shapes["depth/upconv_0_1/w"] == (3, 3, 16, 16)
  assert shapes["depth/outconv_0/w"] == (3, 3, 16, 1)
  assert "gauss_2/out/w" not in shapes and "gauss_2/out/w" in flash3d.param_shapes(3)


@pytest.mark.parametrize("size,pad,expected", [
    ((128, 72), 0, (0, 12, 0, 12)),
    ((576, 320), 32, (32, 32, 32, 32)),  # the paper: 640x384, no extra
    ((384, 256), 32, (32, 32, 32, 32)),  # Flash3D's training size -> 448x320
    ((72, 40), 4, (12, 12, 12, 12)),
    ((65, 33), 0, (15, 15, 16, 16)),
])
def test_network_padding(size, pad, expected):
  left, top, right, bottom = flash3d.network_padding(*size, pad)
  assert (left, top, right, bottom) == expected
  assert (size[0] + left + right) % 32 == 0 and (size[1] + top + bottom) % 32 == 0


def test_forward_shapes_and_sane_random_outputs(params, forward):
  image, depth, _ = _inputs(h=64, w=96)
  out = forward(params, image[None], depth[None])
  expected = {"depth": (1, 2, 64, 96), "offset": (1, 2, 64, 96, 3),
              "opacity_logit": (1, 2, 64, 96), "log_scale": (1, 2, 64, 96, 3),
              "rotation": (1, 2, 64, 96, 4), "features_dc": (1, 2, 64, 96, 3),
              "features_rest": (1, 2, 64, 96, 3, 3)}
  assert {k: v.shape for k, v in out.items()} == expected
  for k, v in out.items():
    assert np.isfinite(np.asarray(v)).all(), k
  np.testing.assert_allclose(out["depth"][0, 0], depth, rtol=1e-6)
  increment = np.asarray(out["depth"][0, 1] - out["depth"][0, 0])
  assert (increment >= np.exp(-10.0) * 0.99).all() and (increment <= np.exp(6.0) * 1.01).all()
  assert increment.std() > 0  # the depth decoder is not saturated at random init
  opacity = np.asarray(jax.nn.sigmoid(out["opacity_logit"]))
  assert 0.2 < opacity.mean() < 0.8 and opacity.std() > 0.01
  np.testing.assert_allclose(np.linalg.norm(out["rotation"], axis=-1), 1.0, rtol=1e-5)
  scales = np.exp(np.asarray(out["log_scale"]))
  assert (scales > 0).all() and 1e-5 < np.median(scales) < 1e-2


def test_forward_needs_multiples_of_32(params):
  image, depth, _ = _inputs(h=40, w=72)
  with pytest.raises(ValueError, match="multiple of 32"):
    flash3d.forward(params, image[None], depth[None])


def test_predictor_pads_crops_and_orders_layer_major(params, predictor, forward):
  image, depth, cam = _inputs()
  scene = predictor(image, depth, cam)
  n = H * W
  assert scene.capacity == 2 * n and scene.sh_degree == 1
  assert scene.sh.shape == (2 * n, 4, 3) and bool(scene.valid.all())
  # The same network on an input padded by hand: zeros for the image, edge for depth.
  bottom, right = 64 - H - TOP, 96 - W - LEFT
  image_p = np.pad(image, ((TOP, bottom), (LEFT, right), (0, 0)))
  depth_p = np.pad(depth, ((TOP, bottom), (LEFT, right)), mode="edge")
  out = jax.tree_util.tree_map(np.asarray,
                               forward(params, image_p[None], depth_p[None]))
  fx, fy, cx, cy = 60.0, 62.0, W / 2 + 1.3, H / 2 - 0.7
  for layer, v, u in [(0, 0, 0), (0, 17, 41), (1, 0, 0), (1, 39, 71), (1, 5, 70)]:
    i = layer * n + v * W + u  # layer-major, row-major pixels
    pv, pu = v + TOP, u + LEFT
    z = out["depth"][0, layer, pv, pu]
    ray = np.array([(u + 0.5 - cx) / fx, (v + 0.5 - cy) / fy, 1.0])
    np.testing.assert_allclose(scene.means[i], z * ray + out["offset"][0, layer, pv, pu],
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(scene.opacity_logits[i], out["opacity_logit"][0, layer, pv, pu],
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(scene.log_scales[i], out["log_scale"][0, layer, pv, pu],
                               rtol=1e-5)
    np.testing.assert_allclose(scene.quats[i], out["rotation"][0, layer, pv, pu], atol=1e-6)
    np.testing.assert_allclose(scene.sh[i, 0], out["features_dc"][0, layer, pv, pu],
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(scene.sh[i, 1:], out["features_rest"][0, layer, pv, pu],
                               rtol=1e-5, atol=1e-6)


def test_zero_offsets_put_layer0_on_the_depth_like_the_geometric_predictor(params):
  """+0.5 pixel centres and the intrinsics shift of the padding, checked by unprojection."""
  w, b = np.array(params["gauss_0"]["out"]["w"]), np.array(params["gauss_0"]["out"]["b"])
  w[..., :3] = 0.0  # the offset channels
  b[:3] = 0.0
  zeroed = dict(params, gauss_0=dict(params["gauss_0"], out={"w": w, "b": b}))
  image, depth, cam = _inputs(seed=3)
  scene = flash3d.Flash3DPredictor(zeroed, pad=PAD, layers=1)(image, depth, cam)
  expected = predictor_lib.unproject(jnp.asarray(depth), cam).reshape(-1, 3)
  np.testing.assert_allclose(scene.means, expected, rtol=1e-6, atol=1e-6)
  geometric = predictor_lib.GeometricPredictor()(image, depth, cam)
  np.testing.assert_allclose(scene.means, geometric.means, rtol=1e-6, atol=1e-6)


def test_colour_is_the_3dgs_sh_degree_1_of_flash3d_outputs(params, predictor):
  """Flash3D's 23 raw channels: DC at 11:14, then f_rest with channel 14 + 3 k + c holding
  SH coefficient k + 1 of colour c ("(sh c)"); both are 3DGS coefficients."""
  image, depth, cam = _inputs(seed=4)
  scene = predictor(image, depth, cam)
  bottom, right = 64 - H - TOP, 96 - W - LEFT
  image_p = np.pad(image, ((TOP, bottom), (LEFT, right), (0, 0)))[None]
  depth_p = np.pad(depth, ((TOP, bottom), (LEFT, right)), mode="edge")[None]
  features = flash3d.encoder(params["encoder"], image_p, depth_p)
  trunk = np.asarray(flash3d.decoder_trunk(params["gauss_0"], features))[0]
  out = params["gauss_0"]["out"]
  raw = trunk @ np.asarray(out["w"])[0, 0] + np.asarray(out["b"])  # the 1x1 conv
  raw = raw[TOP:TOP + H, LEFT:LEFT + W].reshape(H * W, 23)
  n = H * W
  d = np.asarray(scene.means[:n])  # camera at the origin: dir = mean
  d = d / np.linalg.norm(d, axis=-1, keepdims=True)
  x, y, z = d[:, 0:1], d[:, 1:2], d[:, 2:3]
  c0, c1 = 0.28209479177387814, 0.4886025119029199
  coeff = lambda k: raw[:, 14 + 3 * k:14 + 3 * k + 3]
  want = c0 * raw[:, 11:14] - c1 * y * coeff(0) + c1 * z * coeff(1) - c1 * x * coeff(2) + 0.5
  got = sh_lib.sh_to_color(1, scene.sh[:n], scene.means[:n])
  np.testing.assert_allclose(got, np.maximum(want, 0.0), rtol=1e-4, atol=1e-4)


def test_invalid_depth_gives_invalid_gaussians_and_finite_outputs(predictor):
  image, depth, cam = _inputs(seed=5)
  depth[3, 7] = np.nan
  depth[10, 20] = 0.0
  depth[11, 21] = np.inf
  scene = predictor(image, depth, cam)
  for leaf in (scene.means, scene.quats, scene.log_scales, scene.opacity_logits, scene.sh):
    assert np.isfinite(np.asarray(leaf)).all()
  bad = [3 * W + 7, 10 * W + 20, 11 * W + 21]
  valid = np.asarray(scene.valid)
  assert not valid[bad].any() and not valid[[H * W + i for i in bad]].any()
  assert valid.sum() == 2 * (H * W - 3)


def test_jit_compiles_once_per_image_size(params):
  predictor = flash3d.Flash3DPredictor(params, pad=PAD)
  before = predictor._predict._cache_size()  # pylint: disable=protected-access
  image, depth, cam = _inputs(seed=6, h=H + 2, w=W)  # a size no other test uses
  first = predictor(image, depth, cam)
  image2, depth2, _ = _inputs(seed=7, h=H + 2, w=W)
  cam2 = dataclasses.replace(camera_lib.rotate_yaw(cam, 10.0), fx=jnp.float32(70.0))
  second = predictor(image2, depth2, cam2)
  other = flash3d.Flash3DPredictor(jax.tree_util.tree_map(lambda a: 0.5 * a, params), pad=PAD)
  other(np.asarray(image), np.asarray(depth, np.float64), cam)  # new weights, numpy inputs
  assert predictor._predict._cache_size() == before + 1  # pylint: disable=protected-access
  assert not np.allclose(first.means, second.means)


def test_one_layer_is_the_first_layer_of_two(params, predictor):
  image, depth, cam = _inputs(seed=8)
  two = predictor(image, depth, cam)
  one = flash3d.Flash3DPredictor(params, pad=PAD, layers=1)(image, depth, cam)
  assert one.capacity == H * W
  np.testing.assert_allclose(one.means, two.means[:H * W], rtol=1e-6, atol=1e-6)
  np.testing.assert_allclose(one.sh, two.sh[:H * W], rtol=1e-6, atol=1e-6)


# --- the padding band (keep_border) ----------------------------------------------------

KH, KW = H + 2 * PAD, W + 2 * PAD  # the kept grid: 48x80 of the 64x96 network grid


@pytest.fixture(scope="module")
def bordered(params):
  return flash3d.Flash3DPredictor(params, pad=PAD, keep_border=True)


def test_kept_border_layout_is_the_padded_grid_layer_major(params, bordered, forward):
  """Every Gaussian of the pad band, at its padded-grid output, on the ray of cx + pad."""
  assert bordered.border == PAD and flash3d.Flash3DPredictor(params, pad=PAD).border == 0
  image, depth, cam = _inputs(seed=9)
  scene = bordered(image, depth, cam)
  assert scene.capacity == 2 * KH * KW and bool(scene.valid.all())
  bottom, right = 64 - H - TOP, 96 - W - LEFT
  image_p = np.pad(image, ((TOP, bottom), (LEFT, right), (0, 0)))
  depth_p = np.pad(depth, ((TOP, bottom), (LEFT, right)), mode="edge")
  out = jax.tree_util.tree_map(np.asarray, forward(params, image_p[None], depth_p[None]))
  fx, fy, cx, cy = 60.0, 62.0, W / 2 + 1.3, H / 2 - 0.7
  # (layer, v, u) in unpadded pixel coordinates: corners of the band, its inner edge, inside.
  for layer, v, u in [(0, -PAD, -PAD), (0, -1, 30), (1, KH - PAD - 1, KW - PAD - 1),
                      (1, 17, -PAD), (0, 20, 41), (1, H, W + PAD - 1)]:
    i = layer * KH * KW + (v + PAD) * KW + (u + PAD)  # layer-major, row-major kept grid
    pv, pu = v + TOP, u + LEFT
    ray = np.array([(u + 0.5 - cx) / fx, (v + 0.5 - cy) / fy, 1.0])
    want = out["depth"][0, layer, pv, pu] * ray + out["offset"][0, layer, pv, pu]
    np.testing.assert_allclose(scene.means[i], want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(scene.opacity_logits[i], out["opacity_logit"][0, layer, pv, pu],
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(scene.sh[i, 1:], out["features_rest"][0, layer, pv, pu],
                               rtol=1e-5, atol=1e-6)
  # The inner H x W block of each layer is exactly the cropped predictor's output.
  cropped = flash3d.Flash3DPredictor(params, pad=PAD)(image, depth, cam)
  inner = lambda a: np.asarray(a).reshape(2, KH, KW, -1)[:, PAD:PAD + H, PAD:PAD + W]
  for leaf in ("means", "quats", "log_scales", "opacity_logits", "sh"):
    got = inner(getattr(scene, leaf))
    np.testing.assert_allclose(got, np.asarray(getattr(cropped, leaf)).reshape(got.shape),
                               rtol=1e-6, atol=1e-6, err_msg=leaf)


def test_zero_offsets_put_the_band_on_the_replicated_depth_with_shifted_cx(params):
  w, b = np.array(params["gauss_0"]["out"]["w"]), np.array(params["gauss_0"]["out"]["b"])
  w[..., :3] = 0.0
  b[:3] = 0.0
  zeroed = dict(params, gauss_0=dict(params["gauss_0"], out={"w": w, "b": b}))
  image, depth, cam = _inputs(seed=10)
  scene = flash3d.Flash3DPredictor(zeroed, pad=PAD, layers=1, keep_border=True)(image, depth,
                                                                                 cam)
  depth_p = np.pad(depth, PAD, mode="edge")
  cam_p = camera_lib.make_camera(fx=60.0, fy=62.0, cx=W / 2 + 1.3 + PAD, cy=H / 2 - 0.7 + PAD,
                                 width=KW, height=KH)
  expected = predictor_lib.unproject(jnp.asarray(depth_p), cam_p).reshape(-1, 3)
  np.testing.assert_allclose(scene.means, expected, rtol=1e-6, atol=1e-6)


def test_invalid_edge_depth_invalidates_its_band_pixels(bordered):
  image, depth, cam = _inputs(seed=11)
  depth[0, 7] = np.nan  # top edge: its column of the top band replicates it
  depth[20, 20] = 0.0  # interior: no band pixel depends on it
  valid = np.asarray(bordered(image, depth, cam).valid).reshape(2, KH, KW)
  want = np.ones((KH, KW), bool)
  want[:PAD + 1, PAD + 7] = False
  want[PAD + 20, PAD + 20] = False
  np.testing.assert_array_equal(valid, np.stack([want, want]))


def test_keep_pixels_drops_the_band_and_keeps_the_same_hole_gaussians(params, bordered):
  image, depth, cam = _inputs(seed=12)
  with_band = bordered(image, depth, cam)
  cropped = flash3d.Flash3DPredictor(params, pad=PAD)(image, depth, cam)
  hole = np.zeros((H, W), bool)
  hole[:, -9:] = True
  hole[0, 0] = hole[-1, 3] = True  # pixels next to the band
  kept = merge.keep_pixels(with_band, jnp.asarray(hole), border=bordered.border)
  assert gs.num_valid(kept) == 2 * hole.sum()
  valid = np.asarray(kept.valid).reshape(2, KH, KW)
  assert not valid[:, :PAD].any() and not valid[:, -PAD:].any()
  assert not valid[:, :, :PAD].any() and not valid[:, :, -PAD:].any()
  want = gs.compact(merge.keep_pixels(cropped, jnp.asarray(hole)))
  got = gs.compact(kept)
  for leaf in ("means", "quats", "log_scales", "opacity_logits", "sh"):
    np.testing.assert_allclose(getattr(got, leaf), getattr(want, leaf), rtol=1e-6, atol=1e-6,
                               err_msg=leaf)
  with pytest.raises(ValueError, match="border 0"):  # the band's layout without its border
    merge.keep_pixels(with_band, jnp.asarray(hole))
  with pytest.raises(ValueError, match="border must be >= 0"):
    merge.keep_pixels(cropped, jnp.asarray(hole), border=-1)


def test_kept_layout_matches_official_flash3d():
  """The whole rendered point cloud of the torch rendering of the official code (loader
  padding, K_src, compute_gauss_means, render_images' rearrangement) at an official size:
  40x72 + 12 px per side = a 64x96 network input, no alignment padding, nothing cropped."""
  pytest.importorskip("torch", reason="needs the [convert] extra: pip install -e '.[convert]'")
  import flash3d_torch_reference as ref  # pylint: disable=g-import-not-at-top
  model = ref.randomise_(ref.GaussianPredictor(), seed=3).eval()
  flat, _ = flash3d_checkpoint.convert_state_dict(
      {k: v.numpy() for k, v in model.state_dict().items()})
  pad, fx, fy, cx, cy = 12, 55.0, 57.0, 37.1, 19.4
  assert flash3d.network_padding(W, H, pad) == (pad,) * 4
  image, depth, _ = _inputs(seed=13)
  cam = camera_lib.make_camera(fx=fx, fy=fy, cx=cx, cy=cy, width=W, height=H)
  scene = flash3d.Flash3DPredictor(flash3d.unflatten(flat), pad=pad, keep_border=True)(
      image, depth, cam)
  want = ref.official_gaussians(model, image, depth, fx=fx, fy=fy, cx=cx, cy=cy, pad=pad)
  assert scene.capacity == want["xyz"].shape[0] == 2 * 64 * 96
  tol = lambda w: dict(rtol=1e-4, atol=1e-4 * np.abs(w).max())
  checks = {"xyz": scene.means, "opacity": scene.opacities, "scaling": scene.scales,
            "rotation": scene.quats, "features_dc": scene.sh[:, 0],
            "features_rest": scene.sh[:, 1:]}
  for name, got in checks.items():
    np.testing.assert_allclose(np.asarray(got), want[name], err_msg=name, **tol(want[name]))
  # The band is real content: its layer-0 depth is the replicated depth, its layer 1 behind.
  band = np.ones((64, 96), bool)
  band[pad:-pad, pad:-pad] = False
  z = want["depth"].reshape(2, 64, 96)
  np.testing.assert_allclose(z[0][band], np.pad(depth, pad, mode="edge")[band], rtol=1e-6)
  assert (z[1][band] > z[0][band]).all()


def test_from_config_keeps_the_border_by_default(tmp_path):
  path = str(tmp_path / "p.npz")
  flash3d_checkpoint.save_params(path, _small_flat())
  config = default.get_config()
  config.predictor.backend, config.predictor.params, config.input.pad = "flash3d", path, 8
  assert flash3d_checkpoint.predictor_from_config(config).border == 8
  with config.unlocked():
    config.predictor.flash3d_keep_border = False
  assert flash3d_checkpoint.predictor_from_config(config).border == 0


def test_predictor_rejects_mismatched_inputs_and_options(params, predictor):
  image, depth, cam = _inputs()
  with pytest.raises(ValueError, match="do not match"):
    predictor(image[:-1], depth[:-1], cam)
  with pytest.raises(UserError, match="flash3d_layers=3"):
    flash3d.Flash3DPredictor(params, layers=3)
  with pytest.raises(UserError, match="input.pad"):
    flash3d.Flash3DPredictor(params, pad=-1)


def _small_flat():
  """A real 2-layer parameter set with every array (zeros: the loader checks only shapes)."""
  return {k: np.zeros(s, np.float32) for k, s in flash3d.param_shapes(2).items()}


def test_save_load_round_trip_and_manifest(tmp_path):
  flat = {k: np.random.default_rng(0).normal(size=v.shape).astype(np.float32)
          for k, v in _small_flat().items()}
  path = str(tmp_path / "p.npz")
  flash3d_checkpoint.save_params(path, flat, source={"checkpoint": "x.pth"})
  loaded, manifest = flash3d_checkpoint.load_params(path)
  assert manifest["format"] == "fd_jax.completion.flash3d" and manifest["layers"] == 2
  assert manifest["sh_degree"] == 1 and manifest["source"] == {"checkpoint": "x.pth"}
  got = flash3d.flatten(loaded)
  assert set(got) == set(flat)
  for k, v in flat.items():
    np.testing.assert_array_equal(got[k], v)
  assert [p.name for p in tmp_path.iterdir()] == ["p.npz"]  # no temp file left


@pytest.mark.parametrize("case", ["missing_file", "not_npz", "no_manifest", "bad_shape",
                                  "missing_key", "extra_key", "wrong_format"])
def test_load_errors_name_the_problem(tmp_path, case):
  path = str(tmp_path / "p.npz")
  flat = _small_flat()
  if case == "not_npz":
    with open(path, "w") as f:
      f.write("hello")
  elif case == "no_manifest":
    np.savez(path, **flat)
  elif case != "missing_file":
    if case == "bad_shape":
      flat["gauss_1/out/w"] = np.zeros((1, 1, 32, 22), np.float32)
    elif case == "missing_key":
      del flat["encoder/layer2/3/bn2/var"]
    elif case == "extra_key":
      flat["gauss_0/extra"] = np.zeros((3,), np.float32)
    flash3d_checkpoint.save_params(path, flat)
    if case == "wrong_format":
      with np.load(path) as data:
        arrays = dict(data)
      manifest = json.loads(str(arrays["__manifest__"]))
      manifest["version"] = 99
      arrays["__manifest__"] = np.array(json.dumps(manifest))
      np.savez(path, **arrays)
  message = {"missing_file": "not found", "not_npz": "not a readable", "no_manifest":
             "__manifest__", "bad_shape": "gauss_1/out/w has shape", "missing_key":
             "missing encoder/layer2/3/bn2/var", "extra_key": "unexpected gauss_0/extra",
             "wrong_format": "version 99"}[case]
  with pytest.raises(UserError, match=message) as info:
    flash3d_checkpoint.load_params(path)
  assert "convert_flash3d.py" in str(info.value) and "\n" not in str(info.value)


def test_from_config_needs_a_params_file(tmp_path):
  config = default.get_config()
  config.predictor.backend = "flash3d"
  with pytest.raises(UserError, match="needs --config.predictor.params"):
    flash3d_checkpoint.predictor_from_config(config)
  config.predictor.params = str(tmp_path / "nope.npz")
  with pytest.raises(UserError, match="not found"):
    flash3d_checkpoint.predictor_from_config(config)


@pytest.mark.slow
def test_pipeline_smoke_run_with_flash3d(tmp_path):
  flat = flash3d.flatten(flash3d.init_params(jax.random.PRNGKey(2)))
  # Flash3D's init makes 2e-4 m Gaussians that cover nothing; make this untrained model
  # renderable: small offsets, pixel-footprint scales (~3 cm at 3 m), opaque.
  for layer in (0, 1):
    w, b = flat[f"gauss_{layer}/out/w"], flat[f"gauss_{layer}/out/b"]
    w[..., :3] *= 0.01
    b[3], b[4:7] = 3.0, np.log(0.03 / 0.01)
  params = str(tmp_path / "flash3d_random.npz")
  flash3d_checkpoint.save_params(params, flat)
  workdir = tmp_path / "run"
  cmd = [sys.executable, os.path.join(ROOT, "experiments", "complete_scene.py"),
         f"--config={ROOT}/configs/default.py:smoke", f"--workdir={workdir}",
         "--config.predictor.backend=flash3d", f"--config.predictor.params={params}",
         "--config.schedule.angles=(10,)", "--config.input.pad=8"]
  proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=900)
  assert proc.returncode == 0, proc.stderr[-3000:]
  metrics = json.loads((workdir / "metrics.json").read_text())
  # Both layers of I0 with the 8 px band (kept by default), plus new ones.
  assert metrics["num_gaussians"] > 2 * (128 + 16) * (72 + 16)
  from fd_jax.splatting import ply  # pylint: disable=g-import-not-at-top
  scene = ply.read_ply(workdir / "scene.ply")  # the final scene (no scene.npz by default)
  assert np.asarray(scene.sh).shape[1:] == (4, 3) and scene.sh_degree == 1
  assert np.isfinite(np.asarray(scene.means)).all()
  for name in ("scene.ply", "views/+10.png", "contact_sheet.png"):
    assert (workdir / name).is_file(), name


def test_missing_params_is_a_one_line_error_exit_2(tmp_path):
  cmd = [sys.executable, os.path.join(ROOT, "experiments", "complete_scene.py"),
         f"--config={ROOT}/configs/default.py:smoke", f"--workdir={tmp_path / 'run'}",
         "--config.predictor.backend=flash3d"]
  proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
  assert proc.returncode == 2, proc.stderr[-2000:]
  assert proc.stderr.strip().count("\n") == 0 and "convert_flash3d.py" in proc.stderr
  assert not (tmp_path / "run").exists()
