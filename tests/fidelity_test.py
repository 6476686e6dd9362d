"""Fidelity on real photographs at their own resolution (issue #13, item 3).

scikit-image ships real photographs. With assumed intrinsics (70 degree horizontal field
of view) and no depth (a pure-rotation schedule places I0 on a plane, which is exact
there: a rotation about the camera centre is the homography K R K^-1 whatever the
depth), the completed scene rendered at yaw +-10, +-20, +-30 must match
`cv2.warpPerspective(I0, K R K^-1)` (bicubic) on the pixels I0 covers, eroded 3 px, to
>= 33 dB PSNR, and I0 itself at yaw 0 to >= 38 dB. The suite runs the whole pipeline on
one photograph at its native size (chelsea, the smallest); the other four are
`python benchmarks/fidelity_bench.py --check`, which CI runs when its time allows and
which writes the table of docs/results.md (`--results docs/results.md`).
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

pytest.importorskip("skimage", reason="needs scikit-image (the `test` extra)")

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), "benchmarks"))
import fidelity_bench  # pylint: disable=wrong-import-position

from configs import default  # pylint: disable=wrong-import-position
from fd_jax.completion import pipeline, stages  # pylint: disable=wrong-import-position
from fd_jax.completion import schedule  # pylint: disable=wrong-import-position
from fd_jax.data import inputs, writers  # pylint: disable=wrong-import-position

PIPELINE_PHOTO = "chelsea"  # 451x300: the cheapest full run; the rest are the benchmark's


def _config(tmp_path, name):
  image = fidelity_bench.photo(name)
  path = str(tmp_path / f"{name}.png")
  writers.save_png(path, image)
  c = default.get_config()  # the photo's own size: width = height = 0
  c.input.image, c.input.hfov_deg = path, 70.0
  c.output.turntable = False
  return c, image.shape[:2]


def _check(psnrs, name):
  assert len(psnrs) == len(fidelity_bench.ANGLES)
  assert not fidelity_bench.misses(psnrs, name), psnrs


def test_misses_names_each_angle_below_its_target():
  row = [33.5, 33.0, 32.99, 37.9, 40.0, 33.1, float("nan")]
  assert fidelity_bench.misses(row, "x") == [
      "x at yaw -10: 32.99 dB < 33.0 dB", "x at yaw +0: 37.90 dB < 38.0 dB",
      "x at yaw +30: nan dB < 33.0 dB"]


def test_the_input_scene_alone_is_exact_where_the_input_saw(tmp_path):
  """R0 (two Gaussians per pixel, sharp in front, wider behind) needs no optimisation to
  reproduce the exact homography warp of a real photograph."""
  c, shape = _config(tmp_path, "astronaut")
  poses = schedule.evaluation_poses(schedule.poses_from_config(c.schedule), backward_m=0.0)
  view = inputs.load_input(c.input, poses)
  assert view.image.shape[:2] == shape  # native size: 512x512
  scene0, depth0 = stages.initial_scene(c, view, stages.make_predictor(c))
  assert np.all(depth0 == c.depth.constant)  # no depth given: a plane
  _check(fidelity_bench.fidelity(scene0, view, c), "astronaut R0")


@pytest.mark.slow
def test_a_completed_photograph_matches_the_exact_warp(tmp_path):
  """The default pipeline (six poses, Telea, merge optimisation) at the native size."""
  name = PIPELINE_PHOTO
  c, shape = _config(tmp_path, name)
  done = pipeline.complete(c, str(tmp_path / "run"))
  assert done.view.image.shape[:2] == shape
  _check(fidelity_bench.fidelity(done.scene, done.view, c), name)
