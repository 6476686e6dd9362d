"""Tests for fd_jax.backends: captioners, inpainters, depth estimators and the registries."""

import json
import os

import cv2
import numpy as np
import pytest

from configs import default
from fd_jax import backends
from fd_jax.errors import UserError

H, W = 48, 64


def _random_image(seed=0, shape=(H, W)):
  return np.random.default_rng(seed).uniform(size=shape + (3,)).astype(np.float32)


def _hole(top=16, bottom=30, left=22, right=40, shape=(H, W)):
  mask = np.zeros(shape, bool)
  mask[top:bottom, left:right] = True
  return mask


def _tilted_plane():
  """Depth of a tilted plane: inverse depth is affine in the pixel-centre coordinates."""
  v, u = np.mgrid[0:H, 0:W] + 0.5
  return (1.0 / (0.4 + 0.004 * u + 0.003 * v)).astype(np.float32)


# --- captioners -----------------------------------------------------------------------


def test_static_captioner_ignores_the_image():
  cap = backends.StaticCaptioner("a kitchen")
  assert cap(_random_image(), image_name="x.png") == "a kitchen"
  assert cap(np.zeros((2, 2, 3), np.float32)) == "a kitchen"


def _write(path, text):
  with open(path, "w", encoding="utf-8") as f:
    f.write(text)
  return str(path)


def test_mapping_captioner_looks_up_the_base_name(tmp_path):
  path = _write(tmp_path / "captions.json", json.dumps({"3_4.jpg": "a bedroom", "7_4.jpg": 12}))
  cap = backends.MappingCaptioner(path)
  assert cap(_random_image(), image_name="/data/replica/input/3_4.jpg") == "a bedroom"
  assert cap(_random_image(), image_name="3_4.jpg") == "a bedroom"
  assert cap(_random_image(), image_name="7_4.jpg") == "12"  # Non-string values as str.


def test_mapping_captioner_missing_key(tmp_path):
  cap = backends.MappingCaptioner(_write(tmp_path / "c.json", '{"3_4.jpg": "a bedroom"}'))
  with pytest.raises(UserError, match="no caption for '5_4.jpg'"):
    cap(_random_image(), image_name="input/5_4.jpg")


@pytest.mark.parametrize("content, match", [
    ("{not json", "not valid JSON"),
    ('["a", "b"]', "must hold a JSON object"),
    ('"just a string"', "must hold a JSON object"),
])
def test_mapping_captioner_bad_files(tmp_path, content, match):
  with pytest.raises(UserError, match=match):
    backends.MappingCaptioner(_write(tmp_path / "c.json", content))


def test_mapping_captioner_non_utf8_file(tmp_path):
  path = tmp_path / "c.json"
  path.write_bytes(b'{"a": "\xff\xfe"}')
  with pytest.raises(UserError, match="not valid JSON"):
    backends.MappingCaptioner(str(path))


def test_mapping_captioner_missing_or_empty_path(tmp_path):
  with pytest.raises(UserError, match="not found"):
    backends.MappingCaptioner(str(tmp_path / "nope.json"))
  with pytest.raises(UserError, match="mapping_file"):
    backends.MappingCaptioner("")


# --- inpainters -----------------------------------------------------------------------

METHODS = ("telea", "ns")
# Largest fill error on constant regions. cv2's Telea is not exact on constants even in
# 8 bit (OpenCV 4.10+ / 5.x are off by up to 3 levels, cf. opencv/opencv#25404); NS is.
FILL_TOL = {"telea": 4 / 255, "ns": 1 / 255}


@pytest.mark.parametrize("method", METHODS)
def test_inpainter_keeps_observed_pixels_bit_for_bit(method):
  image = _random_image(1)
  mask = _hole()
  out = backends.OpenCVInpainter(method, 5)(image, mask, prompt="ignored", seed=3)
  assert out.shape == image.shape and out.dtype == np.float32
  np.testing.assert_array_equal(out[~mask], image[~mask])
  assert np.all((out >= 0) & (out <= 1))


@pytest.mark.parametrize("method", METHODS)
def test_inpainter_fills_a_hole_in_a_constant_image_with_the_constant(method):
  color = np.array([0.2, 0.5, 0.85], np.float32)  # Distinct channels: no RGB/BGR mix-up.
  image = np.broadcast_to(color, (H, W, 3)).copy()
  image[_hole()] = [1.0, 0.0, 1.0]  # Garbage under the hole must not leak through.
  out = backends.OpenCVInpainter(method, 3)(image, _hole())
  np.testing.assert_allclose(out[_hole()], np.broadcast_to(color, out[_hole()].shape),
                             atol=FILL_TOL[method] + 1e-6)


@pytest.mark.parametrize("method", METHODS)
def test_inpainter_fill_is_between_two_constant_halves(method):
  """Left half dark, right half bright, hole over the edge: values stay in between and
  the hole's left part is darker than its right part."""
  image = np.zeros((H, W, 3), np.float32)
  image[:, : W // 2] = 0.1
  image[:, W // 2:] = 0.9
  mask = _hole(left=W // 2 - 8, right=W // 2 + 8)
  out = backends.OpenCVInpainter(method, 5)(image, mask)
  filled = out[mask]
  tol = FILL_TOL[method] + 1e-6
  assert filled.min() >= 0.1 - tol and filled.max() <= 0.9 + tol
  rows = slice(16, 30)
  assert out[rows, W // 2 - 8].mean() < out[rows, W // 2 + 7].mean() - 0.2


@pytest.mark.parametrize("method", METHODS)
def test_inpainter_empty_mask_returns_a_copy(method):
  image = _random_image(2)
  out = backends.OpenCVInpainter(method, 5)(image, np.zeros((H, W), bool))
  np.testing.assert_array_equal(out, image)
  out[0, 0] = -1.0
  assert image[0, 0, 0] != -1.0  # A copy, not a view.


@pytest.mark.parametrize("method", METHODS)
def test_inpainter_full_mask_gives_neutral_grey(method):
  out = backends.OpenCVInpainter(method, 5)(_random_image(3), np.ones((H, W), bool))
  assert out.dtype == np.float32
  np.testing.assert_array_equal(out, np.full((H, W, 3), 0.5, np.float32))


# --- complete_depth -------------------------------------------------------------------


def test_complete_depth_keeps_known_pixels():
  depth = np.random.default_rng(4).uniform(0.5, 20.0, (H, W)).astype(np.float32)
  known = ~_hole()
  out = backends.complete_depth(depth, known)
  assert out.dtype == np.float32 and out.shape == (H, W)
  # Known pixels make a float32 round trip through inverse depth: at most an ulp or two.
  np.testing.assert_allclose(out[known], depth[known], rtol=3e-7, atol=0)
  assert np.all(np.isfinite(out)) and np.all(out > 0)


def test_complete_depth_with_everything_known_is_the_input():
  depth = np.random.default_rng(5).uniform(1.0, 3.0, (H, W)).astype(np.float32)
  np.testing.assert_array_equal(backends.complete_depth(depth, np.ones((H, W), bool)), depth)


def test_complete_depth_fills_a_fronto_parallel_plane():
  depth = np.full((H, W), 2.5, np.float32)
  hole = _hole()
  depth[hole] = 0.0
  out = backends.complete_depth(depth, ~hole)
  np.testing.assert_allclose(out, 2.5, rtol=1e-6)


def test_complete_depth_treats_invalid_known_values_as_holes():
  depth = np.full((H, W), 4.0, np.float32)
  depth[3, 5], depth[10, 10], depth[20, 30] = np.nan, -1.0, np.inf
  out = backends.complete_depth(depth, np.ones((H, W), bool))
  np.testing.assert_allclose(out, 4.0, rtol=1e-6)


@pytest.mark.parametrize("hole, tol", [
    ((16, 30, 22, 40), 0.05),  # Interior hole (a smooth fill reaches ~4 %).
    ((0, H, W - 12, W), 0.15),  # Strip at the right edge, as after a yaw (~9 %).
])
def test_complete_depth_fills_a_tilted_plane_close_to_the_plane(hole, tol):
  truth = _tilted_plane()
  mask = _hole(*hole)
  depth = np.where(mask, 0.0, truth).astype(np.float32)
  out = backends.complete_depth(depth, ~mask)
  rel = np.abs(out - truth) / truth
  assert rel[mask].max() < tol


def test_complete_depth_without_known_pixels_fails():
  with pytest.raises(ValueError, match="no known pixel"):
    backends.complete_depth(np.ones((H, W), np.float32), np.zeros((H, W), bool))
  with pytest.raises(ValueError, match="no known pixel"):  # Known but all invalid.
    backends.complete_depth(np.zeros((H, W), np.float32), np.ones((H, W), bool))


# --- depth estimators -----------------------------------------------------------------


def test_rendered_depth_needs_a_render():
  est = backends.RenderedDepth()
  with pytest.raises(UserError, match="needs a scene render"):
    est(_random_image())
  with pytest.raises(UserError, match="needs a scene render"):
    est(_random_image(), rendered_depth=np.ones((H, W), np.float32))


def test_rendered_depth_of_an_empty_render_is_a_user_error():
  with pytest.raises(UserError, match="renders nothing at this pose"):
    backends.RenderedDepth()(_random_image(), rendered_depth=np.zeros((8, 8), np.float32),
                             observed=np.zeros((8, 8), bool))


def test_rendered_depth_completes_the_render():
  hole = _hole()
  rendered = np.where(hole, 0.0, 1.75).astype(np.float32)
  out = backends.RenderedDepth()(_random_image(), rendered_depth=rendered, observed=~hole)
  assert out.dtype == np.float32
  np.testing.assert_allclose(out, 1.75, rtol=1e-6)


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan")])
def test_constant_depth_rejects_non_positive_values(value):
  with pytest.raises(UserError, match="must be > 0"):
    backends.ConstantDepth(value)


def test_constant_depth_is_a_plane_of_the_image_size():
  out = backends.ConstantDepth(2)(_random_image(shape=(7, 9)))
  assert out.dtype == np.float32
  np.testing.assert_array_equal(out, np.full((7, 9), 2.0, np.float32))


def test_file_depth(tmp_path):
  depth = np.random.default_rng(6).uniform(1, 5, (H, W)).astype(np.float32)
  path = str(tmp_path / "d.npy")
  np.save(path, depth)
  est = backends.FileDepth(path, png_scale=0.001)
  np.testing.assert_array_equal(est(_random_image(), rendered_depth=None, observed=None), depth)
  with pytest.raises(UserError, match="does not match"):
    est(_random_image(shape=(H, W + 1)))
  with pytest.raises(UserError, match="input.depth"):
    backends.FileDepth("", png_scale=0.001)
  with pytest.raises(UserError, match="not found"):
    backends.FileDepth(str(tmp_path / "missing.npy"), png_scale=0.001)


def test_file_depth_reads_16_bit_png_in_units_of_png_scale(tmp_path):
  raw = np.random.default_rng(7).integers(500, 9000, (H, W)).astype(np.uint16)
  path = str(tmp_path / "d.png")
  assert cv2.imwrite(path, raw)
  out = backends.FileDepth(path, png_scale=0.001)(_random_image())
  np.testing.assert_allclose(out, raw.astype(np.float64) / 1000.0, rtol=1e-6)


# --- registries -----------------------------------------------------------------------


def test_registry_names():
  assert set(backends.CAPTIONERS) == {"static", "mapping", "transformers_vlm"}
  assert set(backends.INPAINTERS) == {"opencv_telea", "opencv_ns", "patchmatch", "sd2_inpaint",
                                      "sdxl_inpaint"}
  assert set(backends.DEPTH_ESTIMATORS) == {"rendered", "constant", "file", "transformers_depth"}


@pytest.mark.parametrize("registry, kind", [
    (backends.CAPTIONERS, "caption"),
    (backends.INPAINTERS, "inpaint"),
    (backends.DEPTH_ESTIMATORS, "depth"),
])
def test_unknown_backend_name_lists_the_choices(registry, kind):
  for name in registry:
    backends.check_backend_name(registry, kind, name)  # Known names pass.
  with pytest.raises(UserError) as info:
    backends.check_backend_name(registry, kind, "stable_diffusion_9000")
  message = str(info.value)
  assert "stable_diffusion_9000" in message and kind in message
  for name in registry:
    assert name in message
  with pytest.raises(UserError):
    backends.make_backend(registry, kind, "nope", default.get_config())


def test_make_backend_from_the_default_config():
  c = default.get_config()
  cap = backends.make_backend(backends.CAPTIONERS, "caption", c.caption.backend, c)
  assert isinstance(cap, backends.StaticCaptioner)
  assert cap(_random_image()) == c.caption.prompt
  inp = backends.make_backend(backends.INPAINTERS, "inpaint", c.inpaint.backend, c)
  assert isinstance(inp, backends.OpenCVInpainter)
  assert (inp.flag, inp.radius) == (cv2.INPAINT_TELEA, c.inpaint.radius)
  ns = backends.make_backend(backends.INPAINTERS, "inpaint", "opencv_ns", c)
  assert ns.flag == cv2.INPAINT_NS
  dep = backends.make_backend(backends.DEPTH_ESTIMATORS, "depth", c.depth.backend, c)
  assert isinstance(dep, backends.RenderedDepth)
  const = backends.make_backend(backends.DEPTH_ESTIMATORS, "depth", "constant", c)
  np.testing.assert_array_equal(const(_random_image()), np.full((H, W), c.depth.constant))
  with pytest.raises(UserError, match="input.depth"):  # No input.depth in the default.
    backends.make_backend(backends.DEPTH_ESTIMATORS, "depth", "file", c)
  with pytest.raises(UserError, match="mapping_file"):  # Neither a file nor a dataset.
    backends.make_backend(backends.CAPTIONERS, "caption", "mapping", c)


def test_make_backend_file_and_mapping_from_config_paths(tmp_path):
  c = default.get_config()
  depth = np.full((H, W), 3.25, np.float32)
  c.input.depth = str(tmp_path / "d.npy")
  np.save(c.input.depth, depth)
  dep = backends.make_backend(backends.DEPTH_ESTIMATORS, "depth", "file", c)
  np.testing.assert_array_equal(dep(_random_image()), depth)
  # The mapping defaults to {dataset}/input/image_prompt_mapping.json...
  os.makedirs(tmp_path / "ds" / "input")
  _write(tmp_path / "ds" / "input" / "image_prompt_mapping.json", '{"0_4.jpg": "from dataset"}')
  c.input.dataset = str(tmp_path / "ds")
  cap = backends.make_backend(backends.CAPTIONERS, "caption", "mapping", c)
  assert cap(_random_image(), image_name="0_4.jpg") == "from dataset"
  # ...and caption.mapping_file wins over it.
  c.caption.mapping_file = _write(tmp_path / "mine.json", '{"0_4.jpg": "from file"}')
  cap = backends.make_backend(backends.CAPTIONERS, "caption", "mapping", c)
  assert cap(_random_image(), image_name="0_4.jpg") == "from file"


@pytest.fixture
def restore_registries():
  """Names a test registers are removed again (the table is process-wide)."""
  from fd_jax.completion import stages  # pylint: disable=g-import-not-at-top,unused-import
  # (stages registers the predictors: saved before, they survive the restore)
  saved = {k: dict(backends.registered(k)) for k in backends.KINDS}
  yield
  for k, table in saved.items():
    backends.registered(k).clear()
    backends.registered(k).update(table)


def test_one_table_holds_every_kind_the_predictors_included():
  from fd_jax.completion import stages  # pylint: disable=g-import-not-at-top  (registers them)
  assert backends.KINDS == ("caption", "inpaint", "depth", "predictor")
  assert backends.registered("caption") is backends.CAPTIONERS
  assert backends.registered("inpaint") is backends.INPAINTERS
  assert backends.registered("depth") is backends.DEPTH_ESTIMATORS
  assert backends.registered("predictor") is stages.PREDICTORS
  assert set(stages.PREDICTORS) == {"geometric", "flash3d"}
  with pytest.raises(UserError, match="unknown backend kind 'colour'.*'caption'"):
    backends.registered("colour")
  with pytest.raises(UserError, match="unknown predictor backend 'nerf'.*'geometric'"):
    backends.check_name("predictor", "nerf")


def test_register_adds_a_name_that_build_makes_from_the_config(restore_registries):
  c = default.get_config()
  seen = []

  def factory(config):
    seen.append(config)
    return backends.StaticCaptioner("mine")

  assert backends.register("caption", "mine", factory) is factory
  backends.check_name("caption", "mine")
  c.caption.backend = "mine"
  assert backends.build("caption", c)(_random_image()) == "mine" and seen == [c]
  # The old (registry, kind, name) lookups see the same table.
  old = backends.make_backend(backends.CAPTIONERS, "caption", "mine", c)
  assert old(_random_image()) == "mine"


def test_registering_an_existing_name_needs_overwrite(restore_registries):
  with pytest.raises(UserError, match="inpaint backend 'opencv_telea' is already registered.*"
                     "overwrite=True"):
    backends.register("inpaint", "opencv_telea", lambda c: None)
  assert backends.INPAINTERS["opencv_telea"] is not None
  replacement = lambda c: "replaced"
  backends.register("inpaint", "opencv_telea", replacement, overwrite=True)
  assert backends.build("inpaint", default.get_config()) == "replaced"
  with pytest.raises(UserError, match="must be callable"):
    backends.register("depth", "mine", "not a factory")
  with pytest.raises(UserError, match="non-empty string"):
    backends.register("depth", "", lambda c: None)
  with pytest.raises(UserError, match="unknown backend kind"):
    backends.register("depths", "mine", lambda c: None)
