"""Tests of fd_jax.evaluation.view_consistency: a method's views -> the record's consistency."""

import json

import ml_collections
import numpy as np
import pytest

from fd_jax.data import synthetic
from fd_jax.errors import UserError
from fd_jax.evaluation import consistency, depth_warp
from fd_jax.evaluation import view_consistency as vc
from fd_jax.splatting import camera

W, H = 160, 90   # the shape of tests/consistency_test.py
SETTINGS = vc.ConsistencySettings(erode_px=2, rel_tol=0.02, border_px=15, dis_preset="medium")


@pytest.fixture(scope="module")
def path_views():
  """Ray-traced views (image, exact depth, camera) of the demo room along a path: yaw
  -10, 0 (the input camera), a 0.1 m step right, then yawed 10 degrees there."""
  room = synthetic.make_room(0)
  cam0 = synthetic.default_camera(W, H)
  right = camera.translate(cam0, np.array([0.1, 0.0, 0.0], np.float32))
  cams = [camera.rotate_yaw(cam0, -10.0), cam0, right, camera.rotate_yaw(right, 10.0)]
  views = [synthetic.render_view(room, c) for c in cams]
  return {"keys": ["-10", "0", "r", "r+10"], "images": [v[0] for v in views],
          "depths": [v[1] for v in views], "cams": cams}


def _all_unseen():
  return [np.ones((H, W), bool)] * 4


def test_pairs_keys_and_each_pair_is_its_consistency_call(path_views):
  v = path_views
  got = vc.view_consistency(v["keys"], v["images"], v["cams"], _all_unseen(),
                            depths=v["depths"], homography_for_rotations=True,
                            settings=SETTINGS)
  assert got["pairs"] == ["-10/0", "0/r", "r/r+10"]
  # Rotation pairs of a 2D method: the exact homography; the translated pair: depth.
  by_rotation = consistency.rotation_consistency(v["images"][0], v["cams"][0], v["images"][1],
                                                 v["cams"][1], _all_unseen()[1], erode_px=2)
  by_depth = consistency.reprojection_consistency(
      v["images"][1], v["depths"][1], v["cams"][1], v["images"][2], v["depths"][2],
      v["cams"][2], _all_unseen()[2], rel_tol=0.02, erode_px=2)
  assert got["reprojection"]["-10/0"] == {"psnr": by_rotation.psnr, "pixels": by_rotation.count}
  assert got["reprojection"]["0/r"] == {"psnr": by_depth.psnr, "pixels": by_depth.count}
  for p in got["pairs"]:  # views of one scene agree
    assert got["reprojection"][p]["psnr"] > 30.0 and got["reprojection"][p]["pixels"] > 5000
  flow = consistency.path_flow_consistency(v["images"], dis_preset="medium", border_px=15)
  assert [got["flow_epe"][p] for p in got["pairs"]] == flow.epe
  assert got["flow_epe"]["mean"] == flow.mean
  json.dumps(got, allow_nan=False)  # plain JSON, no numpy scalars


def test_a_3d_method_goes_through_depth_also_on_rotations(path_views):
  v = path_views
  got = vc.view_consistency(v["keys"][:2], v["images"][:2], v["cams"][:2], _all_unseen()[:2],
                            depths=v["depths"][:2], homography_for_rotations=False,
                            settings=SETTINGS)
  by_depth = consistency.reprojection_consistency(
      v["images"][0], v["depths"][0], v["cams"][0], v["images"][1], v["depths"][1],
      v["cams"][1], _all_unseen()[1], rel_tol=0.02, erode_px=2)
  assert got["reprojection"]["-10/0"] == {"psnr": by_depth.psnr, "pixels": by_depth.count}


def test_a_2d_method_on_rotations_needs_no_depth_and_a_translation_does(path_views):
  v = path_views
  got = vc.view_consistency(v["keys"][:2], v["images"][:2], v["cams"][:2], _all_unseen()[:2],
                            homography_for_rotations=True, settings=SETTINGS)
  assert got["reprojection"]["-10/0"]["pixels"] > 0
  with pytest.raises(ValueError, match="pair 0/r is not a pure rotation"):
    vc.view_consistency(v["keys"], v["images"], v["cams"], _all_unseen(),
                        homography_for_rotations=True, settings=SETTINGS)
  # I0's depth carried to each view (warp_depth_2d, its hole filled): the translated pair
  # of I0's own warps agrees with itself.
  carried = [depth_warp.warp_depth_2d(v["images"][1], v["depths"][1], v["cams"][1], c,
                                      rel_tol=0.02) for c in v["cams"]]
  depths = [depth_warp.fill_hole_depth(c.depth, c.hole) for c in carried]
  got = vc.view_consistency(v["keys"], [c.image for c in carried], v["cams"],
                            [~c.hole for c in carried], depths=depths,
                            homography_for_rotations=True, settings=SETTINGS)
  assert got["reprojection"]["0/r"]["psnr"] > 30.0


def test_inconsistent_views_score_lower(path_views):
  v = path_views
  rng = np.random.default_rng(0)
  noisy = [np.clip(i + rng.normal(scale=0.2, size=i.shape), 0, 1).astype(np.float32)
           for i in v["images"]]
  kw = dict(depths=v["depths"], homography_for_rotations=True, settings=SETTINGS)
  good = vc.view_consistency(v["keys"], v["images"], v["cams"], _all_unseen(), **kw)
  bad = vc.view_consistency(v["keys"], noisy, v["cams"], _all_unseen(), **kw)
  for p in good["pairs"]:
    assert bad["reprojection"][p]["psnr"] < good["reprojection"][p]["psnr"] - 10
  # DIS on 10 degree steps at 160x90 is itself ~2.7 px off; the noise adds ~1.3 px.
  assert bad["flow_epe"]["mean"] > 1.3 * good["flow_epe"]["mean"]


def test_fewer_than_two_views_and_mismatched_lists(path_views):
  v = path_views
  assert vc.view_consistency(v["keys"][:1], v["images"][:1], v["cams"][:1],
                             _all_unseen()[:1], homography_for_rotations=True,
                             settings=SETTINGS) is None
  with pytest.raises(ValueError, match="4 keys but 3 images"):
    vc.view_consistency(v["keys"], v["images"][:3], v["cams"], _all_unseen(),
                        homography_for_rotations=True, settings=SETTINGS)


def test_same_centre():
  cam = synthetic.default_camera(W, H)
  assert vc.same_centre(cam, camera.rotate_yaw(cam, 30.0))
  assert not vc.same_centre(cam, camera.translate(cam, np.array([0, 0, 0.01], np.float32)))


def _section(**kw):
  c = ml_collections.ConfigDict(dict(enabled=True, erode_px=2, rel_tol=0.02, border_px=15,
                                     dis_preset="medium"))
  c.update(kw)
  return c


def test_settings_from_config():
  assert vc.settings_from_config(_section(), frame_size=(120, 68)) == SETTINGS
  assert vc.settings_from_config(_section(enabled=False), frame_size=(120, 68)) is None
  assert vc.settings_from_config(_section(border_px=500), frame_size=None).border_px == 500


@pytest.mark.parametrize("field,value,message", [
    ("erode_px", -1, "consistency.erode_px=-1 must be >= 0"),
    ("rel_tol", -0.5, "consistency.rel_tol=-0.5 must be >= 0"),
    ("dis_preset", "slow", "unknown consistency.dis_preset 'slow'; use one of ultrafast, "
                           "fast, medium"),
    ("border_px", 34, "consistency.border_px=34 leaves nothing of the 120x68 evaluation "
                      "frames"),
])
def test_bad_settings_name_the_field(field, value, message):
  with pytest.raises(UserError) as info:
    vc.settings_from_config(_section(**{field: value}), frame_size=(120, 68))
  assert message in str(info.value) and "\n" not in str(info.value)
