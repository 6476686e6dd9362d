"""Tests of fd_jax.evaluation.consistency: pose-known reprojection PSNR and flow round trips."""

import cv2
import numpy as np
import pytest
from scipy import ndimage

from fd_jax.data import synthetic
from fd_jax.errors import UserError
from fd_jax.evaluation import consistency
from fd_jax.splatting import camera

W, H = 160, 90   # the shape of tests/synthetic_test.py
TOL, ERODE = 0.02, 2
BORDER, PRESET = 15, "medium"


@pytest.fixture(scope="module")
def room_views():
  """Ray-traced views (image, exact depth, camera) of the demo room: the input camera A,
  B moved 0.15 m right and 0.05 m forward, R yawed 10 degrees."""
  room = synthetic.make_room(0)
  cam_a = synthetic.default_camera(W, H)
  cams = {"a": cam_a, "b": camera.translate(cam_a, np.array([0.15, 0.0, 0.05], np.float32)),
          "r": camera.rotate_yaw(cam_a, 10.0)}
  return {k: synthetic.render_view(room, c) + (c,) for k, c in cams.items()}


def _all():
  return np.ones((H, W), bool)


def test_views_of_one_scene_reproject_consistently_and_a_wrong_view_does_not(room_views):
  ia, da, ca = room_views["a"]
  ib, db, cb = room_views["b"]
  good = consistency.reprojection_consistency(ia, da, ca, ib, db, cb, _all(), rel_tol=TOL,
                                              erode_px=ERODE)
  assert good.count > 0.5 * H * W and good.psnr > 30.0
  assert good.mask.shape == (H, W) and good.warped.shape == (H, W, 3)
  # The right pixels: B against A's sample there, recomputed independently.
  err = np.mean((good.warped - ib)[good.mask] ** 2)
  assert good.psnr == pytest.approx(-10 * np.log10(err), abs=1e-3)
  wrong = consistency.reprojection_consistency(ia, da, ca, ib[::-1].copy(), db, cb, _all(),
                                               rel_tol=TOL, erode_px=ERODE)
  assert wrong.count == good.count and wrong.psnr < 15.0


def test_occluded_pixels_do_not_count(room_views):
  ia, da, ca = room_views["a"]
  ib, db, cb = room_views["b"]
  good = consistency.reprojection_consistency(ia, da, ca, ib, db, cb, _all(), rel_tol=TOL,
                                              erode_px=0)
  # A surface 1 m nearer in A's depth hides a block of A: B's rays there are occluded.
  hidden = da.copy()
  hidden[30:60, 60:100] -= 1.0
  part = consistency.reprojection_consistency(ia, hidden, ca, ib, db, cb, _all(),
                                              rel_tol=TOL, erode_px=0)
  assert part.count < good.count - 600 and not (part.mask & ~good.mask).any()


def test_the_counted_mask_is_the_eroded_overlap_with_the_unseen_region(room_views):
  ia, da, ca = room_views["a"]
  ib, db, cb = room_views["b"]
  unseen = np.zeros((H, W), bool)
  unseen[20:50, 30:80] = True
  unseen[:, 150:] = True  # touching the image border: the border does not erode
  full = consistency.reprojection_consistency(ia, da, ca, ib, db, cb, _all(), rel_tol=TOL,
                                              erode_px=0)
  out = consistency.reprojection_consistency(ia, da, ca, ib, db, cb, unseen, rel_tol=TOL,
                                             erode_px=ERODE)
  expected = ndimage.binary_erosion(full.mask & unseen, np.ones((5, 5), bool), border_value=1)
  np.testing.assert_array_equal(out.mask, expected)
  assert 0 < out.count == expected.sum() < (unseen & full.mask).sum()


def test_empty_masks_give_none_and_zero(room_views):
  ia, da, ca = room_views["a"]
  ib, db, cb = room_views["b"]
  none = np.zeros((H, W), bool)
  out = consistency.reprojection_consistency(ia, da, ca, ib, db, cb, none, rel_tol=TOL,
                                             erode_px=ERODE)
  assert out.psnr is None and out.count == 0 and not out.mask.any()
  blob = np.zeros((H, W), bool)
  blob[40:44, 40:44] = True  # 4x4: nothing survives a 2 px erosion
  out = consistency.reprojection_consistency(ia, da, ca, ib, db, cb, blob, rel_tol=TOL,
                                             erode_px=ERODE)
  assert out.psnr is None and out.count == 0
  behind = camera.rotate_yaw(ca, 180.0)  # facing away: nothing of A's view in common
  out = consistency.rotation_consistency(ia, ca, ia, behind, _all(), erode_px=ERODE)
  assert out.psnr is None and out.count == 0
  out = consistency.reprojection_consistency(ia, da, ca, ia, da, behind, _all(), rel_tol=TOL,
                                             erode_px=ERODE)
  assert out.psnr is None and out.count == 0


def test_the_homography_agrees_with_the_depth_path_on_a_pure_rotation(room_views):
  ia, da, ca = room_views["a"]
  ir, dr, cr = room_views["r"]
  by_depth = consistency.reprojection_consistency(ia, da, ca, ir, dr, cr, _all(), rel_tol=TOL,
                                                  erode_px=ERODE)
  by_rotation = consistency.rotation_consistency(ia, ca, ir, cr, _all(), erode_px=ERODE)
  # The depth test only removes pixels (depth edges, grazing floor and ceiling).
  assert not (by_depth.mask & ~by_rotation.mask).any()
  assert by_depth.count > 0.5 * by_rotation.count > 0.25 * H * W
  both = by_depth.mask & by_rotation.mask
  np.testing.assert_allclose(by_depth.warped[both], by_rotation.warped[both], atol=2e-3)
  assert by_rotation.psnr > 30.0 and abs(by_depth.psnr - by_rotation.psnr) < 1.5
  # The part turned away from A is what the rotation's mask leaves out: the right edge.
  assert not by_rotation.mask[:, -10:].any() and by_rotation.mask[:, :W // 2].mean() > 0.9


def test_bad_pairs(room_views):
  ia, da, ca = room_views["a"]
  ib, db, cb = room_views["b"]
  with pytest.raises(ValueError, match="one centre"):
    consistency.rotation_consistency(ia, ca, ib, cb, _all(), erode_px=ERODE)
  with pytest.raises(ValueError, match=r"view B: image \(90, 159, 3\), depth \(90, 160\) do "
                     "not match its 160x90 camera"):
    consistency.reprojection_consistency(ia, da, ca, ib[:, 1:], db, cb, _all(), rel_tol=TOL,
                                         erode_px=ERODE)
  with pytest.raises(ValueError, match="unseen_b has shape"):
    consistency.reprojection_consistency(ia, da, ca, ib, db, cb, _all()[1:], rel_tol=TOL,
                                         erode_px=ERODE)


# -- forward-backward flow ---------------------------------------------------------------------

def test_forward_backward_epe_of_known_flows():
  h, w = 20, 30
  f12 = np.broadcast_to(np.array([2.5, 1.0], np.float32), (h, w, 2))
  np.testing.assert_allclose(consistency.forward_backward_epe(f12, -f12), 0.0, atol=1e-6)
  np.testing.assert_allclose(consistency.forward_backward_epe(f12, np.zeros_like(f12)),
                             np.hypot(2.5, 1.0), rtol=1e-6)
  # f21 linear in x: sampled bilinearly at p + f12(p) it is exactly a (x + 2.5).
  xs = np.broadcast_to(np.arange(w, dtype=np.float32), (h, w))
  f21 = np.stack([0.1 * xs, np.zeros_like(xs)], -1)
  epe = consistency.forward_backward_epe(f12, f21)
  expected = np.hypot(2.5 + 0.1 * (xs + 2.5), 1.0)
  inner = (slice(0, h - 1), slice(0, w - 3))  # p + f12(p) inside the frame
  np.testing.assert_allclose(epe[inner], expected[inner], rtol=1e-3)


def _texture(seed, h, w):
  rng = np.random.default_rng(seed)
  small = rng.uniform(size=(h // 4, w // 4, 3)).astype(np.float32)
  return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC).clip(0, 1)


@pytest.fixture(scope="module")
def frames():
  """A textured image and the same view shifted by (-3, +2) px, cut from one larger image."""
  big = _texture(0, 120, 160)
  return big[10:100, 10:130], big[8:98, 13:133]


def test_dis_flow_finds_a_translation(frames):
  flow = consistency.dis_flow(*frames, dis_preset=PRESET)
  assert flow.shape == (90, 120, 2) and flow.dtype == np.float32
  np.testing.assert_allclose(np.median(flow[BORDER:-BORDER, BORDER:-BORDER], axis=(0, 1)),
                             [-3.0, 2.0], atol=0.05)


def test_flow_consistency_is_small_for_a_translation_and_large_for_an_inconsistent_half(frames):
  f1, f2 = frames
  assert consistency.flow_consistency(f1, f1, dis_preset=PRESET, border_px=BORDER) == 0.0
  shifted = consistency.flow_consistency(f1, f2, dis_preset=PRESET, border_px=BORDER)
  assert shifted < 0.1
  f3 = f2.copy()
  f3[:, 60:] = _texture(1, 90, 120)[:, 60:]  # the right half shows something else
  broken = consistency.flow_consistency(f1, f3, dis_preset=PRESET, border_px=BORDER)
  assert broken > 0.3 and broken > 10 * shifted


def test_path_flow_consistency_is_per_pair_and_their_mean(frames):
  f1, f2 = frames
  f3 = np.ascontiguousarray(f2[:, ::-1])
  path = consistency.path_flow_consistency([f1, f2, f3], dis_preset=PRESET, border_px=BORDER)
  pairs = [consistency.flow_consistency(a, b, dis_preset=PRESET, border_px=BORDER)
           for a, b in ((f1, f2), (f2, f3))]
  assert path.epe == pytest.approx(pairs) and path.mean == pytest.approx(np.mean(pairs))
  assert path.epe[0] < 0.1 < path.epe[1]


def test_flow_bad_inputs(frames):
  f1, f2 = frames
  with pytest.raises(UserError, match="at least 2 frames"):
    consistency.path_flow_consistency([f1], dis_preset=PRESET, border_px=BORDER)
  with pytest.raises(UserError, match="unknown DIS preset 'slow'"):
    consistency.flow_consistency(f1, f2, dis_preset="slow", border_px=BORDER)
  with pytest.raises(UserError, match="border crop of 45 px"):
    consistency.flow_consistency(f1, f2, dis_preset=PRESET, border_px=45)
  with pytest.raises(UserError, match="differ in size"):
    consistency.flow_consistency(f1, f2[:-1], dis_preset=PRESET, border_px=BORDER)
