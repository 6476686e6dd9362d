"""Real data: the left Middlebury 'motorcycle' view splatted at the right camera."""

import functools
import importlib.util
import os

import numpy as np
import pytest

from configs import default

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@functools.lru_cache(maxsize=None)  # absl flags can be defined only once
def _program():
  spec = importlib.util.spec_from_file_location(
      "motorcycle_stereo", os.path.join(ROOT, "experiments", "motorcycle_stereo.py"))
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module


@pytest.fixture(scope="module")
def result():
  pytest.importorskip("skimage", reason="needs scikit-image (the `test` extra)")
  return _program().evaluate(default.get_config(), scale=0.25)


def test_splatting_with_true_depth_predicts_the_real_right_view(result):
  metrics, _ = result
  assert metrics["covered_fraction"] > 0.6
  # The un-warped left image is ~13 dB from the right one; splatting with the true
  # depth at the true pose must bring it much closer (about 25 dB measured).
  assert metrics["psnr"] > metrics["psnr_unwarped"] + 6.0
  assert metrics["ssim"] > metrics["ssim_unwarped"] + 0.2


def test_pair_geometry_matches_the_calibration():
  program = _program()
  _, _, depth, left_cam, right_cam = program.load_pair(0.25)
  # The right camera sits B to the right of the left one, principal point doffs later.
  np.testing.assert_allclose(np.asarray(right_cam.camera_center), [program.BASELINE_M, 0, 0],
                             atol=1e-6)
  np.testing.assert_allclose(np.asarray(left_cam.camera_center), 0.0, atol=1e-7)
  np.testing.assert_allclose(float(right_cam.cx - left_cam.cx),
                             program.DOFFS * right_cam.width / 741, rtol=1e-5)
  finite = np.isfinite(depth)
  assert finite.mean() > 0.85  # invalid disparities (inf) are a few percent
  assert np.all(depth[finite] > 1.0) and np.all(depth[finite] < 20.0)  # metres


@pytest.fixture(scope="module")
def completed():
  pytest.importorskip("skimage", reason="needs scikit-image (the `test` extra)")
  return _program().evaluate_completed(default.get_config(), scale=0.25)


def test_the_completed_scene_at_the_right_camera(completed, result):
  """The pipeline run from the left view to the right camera's pose: its completed scene
  keeps R0's quality where R0 covers the real right view, and fills the rest; the depth
  warp baseline is scored beside it on the full frame."""
  got, images = completed
  assert images["completed"].shape == images["warp_depth_2d"].shape == (125, 185, 3)
  assert got["r0_covered_fraction"] == pytest.approx(result[0]["covered_fraction"], abs=0.03)
  assert got["pipeline_psnr_covered"] > got["r0_psnr_covered"] - 0.3
  assert got["pipeline_psnr_seen"] > got["r0_psnr_seen"] - 0.3
  assert got["pipeline_psnr"] > result[0]["psnr_unwarped"] + 6.0  # full frame, holes filled
  assert 0.05 < got["warp_depth_2d_hole_fraction"] < 0.4
  # Measured at 0.25x: 23.3 dB against 21.9 (covered 24.5 against R0 24.3).
  assert got["pipeline_psnr"] > got["warp_depth_2d_psnr"] + 0.5


def test_the_figure_of_the_target_is_scored_on_its_own_pixels(completed):
  """Issue #25's 25.3 dB was measured on a single-layer splat's covered pixels; today's R0
  covers more (disocclusion edges, where every method is worst). `reference_mask` is that
  splat's mask: fewer pixels than R0's, scoring higher for R0 and the completed scene."""
  got, _ = completed
  program = _program()
  assert program.REFERENCE_PREDICTOR == {"scale_factor": 0.5, "second_layer": False}
  mask = program.reference_mask(default.get_config(), scale=0.25)
  assert mask.shape == (125, 185) and mask.dtype == bool
  assert got["reference_fraction"] == pytest.approx(mask.mean())
  assert 0.7 < got["reference_fraction"] < got["r0_covered_fraction"] - 0.02
  assert got["r0_psnr_reference"] > got["r0_psnr_covered"] + 0.5
  assert got["pipeline_psnr_reference"] > got["pipeline_psnr_covered"] + 0.5
  assert got["pipeline_psnr_reference"] > got["warp_depth_2d_psnr_reference"]
