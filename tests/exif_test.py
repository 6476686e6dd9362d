"""Tests for fd_jax.data.exif (focal length from EXIF tags); load_input's use of it is in
inputs_test.py."""

import math

import numpy as np
import pytest
from PIL import Image

from fd_jax.data import exif

FOCAL_35MM, FOCAL, X_RES, UNIT, EXIF_WIDTH = 41989, 37386, 41486, 41488, 40962


def _save(path, tags, *, size=(120, 80), fmt="JPEG"):
  e = Image.Exif()
  e[271] = "fd_jax test"  # Make: Pillow drops a sub-IFD under an empty IFD0 from PNGs
  if tags:  # assigned as a dict: Pillow 10.0 (the floor) drops edits of get_ifd()'s dict
    e[0x8769] = dict(tags)
  Image.fromarray(np.zeros((size[1], size[0], 3), np.uint8)).save(path, format=fmt, exif=e)
  return str(path)


def test_read_tags_keeps_present_positive_values(tmp_path):
  path = _save(tmp_path / "a.jpg", {FOCAL: 4.5, FOCAL_35MM: 0, X_RES: (1, 0), UNIT: 4})
  assert exif.read_tags(path) == {"FocalLength": 4.5, "FocalPlaneResolutionUnit": 4.0}
  (tmp_path / "b.jpg").write_bytes(b"not an image")
  assert exif.read_tags(str(tmp_path / "b.jpg")) == {}
  assert exif.read_tags(str(tmp_path / "missing.jpg")) == {}


def test_35mm_equivalent_against_the_field_of_view(tmp_path):
  """36 mm across the longer side: hfov = 2 atan(18 / f35) for a landscape image."""
  got = exif.focal_from_exif(_save(tmp_path / "a.jpg", {FOCAL_35MM: 35}), 120, 80)
  assert got.source == "exif_35mm" and got.detail == "FocalLengthIn35mmFilm 35 mm"
  assert math.degrees(2 * math.atan(60 / got.fx)) == pytest.approx(
      math.degrees(2 * math.atan(18 / 35)))


@pytest.mark.parametrize("unit, per_unit", [(2, 25.4), (3, 10.0), (4, 1.0), (5, 0.001)])
def test_focal_plane_resolution_units(tmp_path, unit, per_unit):
  # 200 px per mm on a sensor recorded at 240 px wide; the file is 120 px wide.
  tags = {FOCAL: 3.0, X_RES: 200.0 * per_unit, UNIT: unit, EXIF_WIDTH: 240}
  got = exif.focal_from_exif(_save(tmp_path / "a.png", tags, fmt="PNG"), 120, 80)
  assert got.source == "exif_focal_sensor"
  assert got.fx == pytest.approx(3.0 * 200.0 * 120 / 240)
  assert "sensor width 1.2 mm" in got.detail


def test_order_and_absence(tmp_path):
  both = _save(tmp_path / "a.jpg", {FOCAL: 4.0, FOCAL_35MM: 28, X_RES: 1000.0, UNIT: 3})
  assert exif.focal_from_exif(both, 120, 80).source == "exif_35mm"
  user = exif.focal_from_exif(both, 120, 80, sensor_width_mm=4.8)
  assert (user.source, user.fx) == ("exif_focal_sensor", pytest.approx(4.0 * 120 / 4.8))
  assert exif.focal_from_exif(_save(tmp_path / "b.jpg", {FOCAL: 4.0}), 120, 80) is None
  bad_unit = _save(tmp_path / "c.jpg", {FOCAL: 4.0, X_RES: 1000.0, UNIT: 7})
  assert exif.focal_from_exif(bad_unit, 120, 80) is None
  assert exif.focal_from_exif(_save(tmp_path / "d.jpg", {}), 120, 80) is None
