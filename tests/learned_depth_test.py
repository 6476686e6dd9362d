"""Tests for fd_jax.backends.learned_depth: tiny Depth Anything models built locally.

The alignment maths runs everywhere; the model tests need the [depth] extra.
"""

import os
import sys

import cv2
import numpy as np
import pytest

from configs import default
from fd_jax import backends
from fd_jax.backends import learned_depth as ld
from fd_jax.errors import UserError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXTRA = "needs the [depth] extra: pip install -e '.[depth]'"
H, W = 72, 128


def _image(seed=0):
  return np.random.default_rng(seed).uniform(size=(H, W, 3)).astype(np.float32)


def _scene_depth():
  v, u = np.mgrid[0:H, 0:W] + 0.5
  return (1.0 / (0.2 + 0.002 * u + 0.001 * v)).astype(np.float32)  # a tilted plane, 2-5 m


def _observed():
  obs = np.ones((H, W), bool)
  obs[:, 100:] = False  # the new strip after a yaw
  return obs


# --- alignment maths (no torch) -------------------------------------------------------


def test_disparity_alignment_recovers_metric_depth_in_the_hole():
  z = _scene_depth()
  disparity = 7.0 / z + 0.4  # affine-invariant inverse depth, as relative models give
  out, (s, t) = ld.disparity_to_depth(disparity, z, _observed(), iters=10, median_m=3.0,
                                      max_factor=10.0)
  np.testing.assert_allclose(out, z, rtol=1e-3)  # also in the unobserved strip
  assert s == pytest.approx(1 / 7.0, rel=1e-3) and t == pytest.approx(-0.4 / 7.0, rel=1e-2)


def test_disparity_alignment_is_robust_to_outliers_and_clamps_far():
  z = _scene_depth()
  disparity = 7.0 / z + 0.4
  disparity[5:10, 5:40] *= 1.5  # a wrong (too near) blob on observed pixels
  disparity[30:40, 110:] = 0.4 + 1e-9  # 'infinitely far' in the hole
  out, _ = ld.disparity_to_depth(disparity, z, _observed(), iters=10, median_m=3.0,
                                 max_factor=10.0)
  good = _observed().copy()
  good[5:10, 5:40] = False
  np.testing.assert_allclose(out[good], z[good], rtol=5e-3)
  assert np.isfinite(out).all() and out.max() <= 10.0 * z[_observed()].max() * 1.0001


def test_too_few_observed_pixels_falls_back_to_the_median_scale():
  z = _scene_depth()
  obs = np.zeros((H, W), bool)
  obs[0, :5] = True
  out, (s, _) = ld.disparity_to_depth(1.0 / z, z, obs, iters=10, median_m=2.5,
                                      max_factor=10.0)
  assert np.isnan(s) and np.median(out) == pytest.approx(2.5, rel=1e-3)


def test_median_scaled_depth():
  d = np.linspace(0.5, 2.0, H * W).reshape(H, W).astype(np.float32)
  z = ld.median_scaled_depth(d, 4.0)
  assert np.median(z) == pytest.approx(4.0, rel=1e-3)
  np.testing.assert_allclose(z * d, (z * d).mean(), rtol=1e-4)  # z proportional to 1 / d


def test_missing_extra_is_a_user_error_naming_it(monkeypatch):
  monkeypatch.setitem(sys.modules, "torch", None)
  c = default.get_config("smoke")
  with pytest.raises(UserError, match=r"depth.backend=transformers_depth needs the \[depth\]"):
    backends.make_backend(backends.DEPTH_ESTIMATORS, "depth", "transformers_depth", c)


# --- tiny models ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def models(tmp_path_factory):
  pytest.importorskip("torch", reason=EXTRA)
  pytest.importorskip("transformers", reason=EXTRA)
  import tiny_models  # pylint: disable=g-import-not-at-top
  root = tmp_path_factory.mktemp("depth_models")
  return {"metric": tiny_models.save_depth_anything(root / "metric", metric=True),
          "relative": tiny_models.save_depth_anything(root / "relative", metric=False)}


def _config(path, **depth):
  c = default.get_config("smoke")
  c.depth.backend = "transformers_depth"
  c.depth.model_path = str(path)
  c.depth.device = "cpu"
  for k, v in depth.items():
    setattr(c.depth, k, v)
  return c


def _make(path, **depth):
  return backends.make_backend(backends.DEPTH_ESTIMATORS, "depth", "transformers_depth",
                               _config(path, **depth))


def _reference_prediction(path, image):
  """The model's output by hand: processor, forward pass, bilinear resize (cv2)."""
  import torch  # pylint: disable=g-import-not-at-top
  import transformers  # pylint: disable=g-import-not-at-top
  proc = transformers.AutoImageProcessor.from_pretrained(path, local_files_only=True)
  model = transformers.AutoModelForDepthEstimation.from_pretrained(
      path, local_files_only=True).eval()
  pixels = proc(images=(image * 255 + 0.5).astype(np.uint8), return_tensors="pt")
  with torch.no_grad():
    raw = model(**pixels).predicted_depth[0].numpy()
  return cv2.resize(raw, (W, H), interpolation=cv2.INTER_LINEAR)


def test_metric_model_gives_metres_at_the_image_size(models):
  est = _make(models["metric"])
  assert est.mode == "metric"  # from depth_estimation_type in config.json
  image = _image()
  depth = est(image)
  assert depth.shape == (H, W) and depth.dtype == np.float32
  assert (depth > 0).all() and depth.max() <= 20.0  # the head's max_depth
  np.testing.assert_allclose(depth, _reference_prediction(models["metric"], image), rtol=1e-3,
                             atol=1e-3)
  assert depth.std() > 0.05  # the map depends on the pixels
  # With a render the metric output is returned as is (the pipeline aligns it).
  np.testing.assert_array_equal(est(image, rendered_depth=_scene_depth(),
                                    observed=_observed()), depth)


def test_relative_model_is_aligned_to_the_render(models):
  est = _make(models["relative"])
  assert est.mode == "relative"
  image = _image(1)
  disparity = est.predict(image)
  assert disparity.shape == (H, W) and (disparity > 0).all() and disparity.std() > 0.1
  # A scene whose inverse depth is an affine map of the network's disparity: aligning
  # on the observed pixels must give it back everywhere, the unobserved strip included.
  truth = (1.0 / (0.05 * disparity - 0.5)).astype(np.float32)
  assert (truth > 0).all()
  depth = est(image, rendered_depth=truth, observed=_observed())
  np.testing.assert_allclose(depth, truth, rtol=2e-3)


def test_relative_model_without_a_render_uses_the_median_scale(models):
  est = _make(models["relative"], relative_median_m=2.0)
  depth = est(_image())
  assert np.median(depth) == pytest.approx(2.0, rel=1e-3) and (depth > 0).all()


def test_mode_override(models):
  est = _make(models["metric"], mode="relative")
  assert est.mode == "relative"
  depth = est(_image(), rendered_depth=_scene_depth(), observed=_observed())
  assert depth.shape == (H, W) and np.isfinite(depth).all() and (depth > 0).all()


def test_errors(models, tmp_path):
  with pytest.raises(UserError, match="--config.depth.model_path=DIR is required"):
    _make("")
  with pytest.raises(UserError, match="is not a folder"):
    _make(tmp_path / "missing")
  with pytest.raises(UserError, match="has no config.json"):
    _make(tmp_path)
  with open(os.path.join(models["metric"], "config.json"), encoding="utf-8") as f:
    (tmp_path / "config.json").write_text(f.read())
  with pytest.raises(UserError, match="has no weights"):
    _make(tmp_path)
  (tmp_path / "model.safetensors").write_bytes(b"not a safetensors file")
  with pytest.raises(UserError, match="cannot load a depth-estimation model"):
    _make(tmp_path)
  with pytest.raises(UserError, match="unknown depth.mode"):
    _make(models["metric"], mode="stereo")
  with pytest.raises(UserError, match="unknown depth.device"):
    _make(models["metric"], device="npu")
