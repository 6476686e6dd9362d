"""Tests of fd_jax.evaluation.depth_warp.warp_depth_2d against independent warps."""

import cv2
import numpy as np
import pytest

from fd_jax.completion import predictor, reproject
from fd_jax.data import synthetic
from fd_jax.evaluation import depth_warp
from fd_jax.splatting import camera

W, H = 48, 32   # the shapes of tests/reproject_test.py
F = 40.0
TOL = 0.02      # configs/default.py's reproject.rel_tol


def _cam(**kw):
  return camera.make_camera(fx=F, fy=F, cx=W / 2 + 0.3, cy=H / 2 - 0.2, width=W, height=H,
                            **kw)


def _texture(seed=0, h=H, w=W):
  rng = np.random.default_rng(seed)
  img = rng.uniform(size=(h // 4, w // 4, 3)).astype(np.float32)
  return cv2.resize(img, (w, h), interpolation=cv2.INTER_CUBIC).clip(0, 1)


def _warp(img, depth, src, dst):
  return depth_warp.warp_depth_2d(img, depth, src, dst, rel_tol=TOL)


def test_identity_reproduces_the_image_and_skips_pixels_without_depth():
  img = _texture()
  depth = np.full((H, W), 2.0, np.float32)
  depth[3:6, 4:9] = 0.0
  depth[10, 10], depth[11, 12], depth[12, 14] = np.nan, np.inf, -1.0
  out = _warp(img, depth, _cam(), _cam())
  no_depth = ~(np.isfinite(depth) & (depth > 0))
  np.testing.assert_array_equal(out.hole, no_depth)
  np.testing.assert_allclose(out.image[~no_depth], img[~no_depth], atol=1e-6)
  np.testing.assert_allclose(out.depth[~no_depth], 2.0, rtol=1e-6)
  assert (out.image[no_depth] == 0).all() and (out.depth[no_depth] == 0).all()
  assert out.image.dtype == np.float32 and out.depth.dtype == np.float32


def test_integer_shift_of_a_fronto_parallel_plane_is_the_shifted_image():
  img, z = _texture(1), 2.0
  # Moving the camera by (tx, ty) shifts a plane at depth z by -f t / z: 3 px and 2 px.
  dst = camera.translate(_cam(), np.array([3 * z / F, 2 * z / F, 0.0], np.float32))
  out = _warp(img, np.full((H, W), z, np.float32), _cam(), dst)
  np.testing.assert_allclose(out.image[:H - 2, :W - 3], img[2:, 3:], atol=1e-5)
  expected_hole = np.zeros((H, W), bool)
  expected_hole[H - 2:], expected_hole[:, W - 3:] = True, True
  np.testing.assert_array_equal(out.hole, expected_hole)
  np.testing.assert_allclose(out.depth[~expected_hole], z, rtol=1e-5)


def test_subpixel_shift_is_bilinear_interpolation():
  img, z = _texture(2), 2.0
  sx, sy = 2.25, 1.5
  dst = camera.translate(_cam(), np.array([sx * z / F, sy * z / F, 0.0], np.float32))
  out = _warp(img, np.full((H, W), z, np.float32), _cam(), dst)
  # Independent: out(u, v) = I0(u + sx, v + sy), bilinear, written out by hand.
  a, b = sx - 2, sy - 1
  s = lambda dv, du: img[1 + dv:H - 3 + dv, 2 + du:W - 4 + du]
  expected = ((1 - a) * (1 - b) * s(0, 0) + a * (1 - b) * s(0, 1) + (1 - a) * b * s(1, 0)
              + a * b * s(1, 1))
  np.testing.assert_allclose(out.image[:H - 4, :W - 6], expected, atol=1e-4)
  assert not out.hole[:H - 2, :W - 3].any() and out.hole[:, W - 2:].all()


def test_pure_rotation_matches_the_exact_homography_warp():
  img = _texture(3)
  src = _cam()
  dst = camera.rotate_yaw(src, 7.0)
  rays = np.asarray(predictor.pixel_rays(src))
  depth = (3.0 / np.linalg.norm(rays, axis=-1)).astype(np.float32)  # a sphere about the centre
  out = _warp(img, depth, src, dst)
  exact, seen = reproject.warp_rotation(img, src, dst)  # bicubic homography warp
  assert not (out.hole & seen).any()  # every ray I0 framed arrives
  assert 0.1 < out.hole.mean() < 0.3
  interior = seen & ~out.hole
  psnr = lambda a, b: -10 * np.log10(np.mean((a - b)[interior] ** 2))
  assert psnr(out.image, exact) > 35.0
  # The same map sampled bilinearly (what the tent splat is for a local shift).
  hom = reproject.rotation_homography(dst, src)
  ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
  p = np.stack([xs, ys, np.ones_like(xs)], -1) @ hom.T
  bilinear = cv2.remap(img, (p[..., 0] / p[..., 2]).astype(np.float32),
                       (p[..., 1] / p[..., 2]).astype(np.float32), cv2.INTER_LINEAR)
  assert psnr(out.image, bilinear) > 45.0


def _occluder_scene():
  """A textured wall at z = 4 and a uniform red card at z = 2 over source pixels
  [12, 20) x [16, 28); the target camera moved 0.3 m right: card 6 px left, wall 3 px."""
  wall = _texture(4) * np.array([0.3, 0.6, 1.0], np.float32)
  img, depth = wall.copy(), np.full((H, W), 4.0, np.float32)
  img[12:20, 16:28] = (1.0, 0.0, 0.0)
  depth[12:20, 16:28] = 2.0
  dst = camera.translate(_cam(), np.array([0.3, 0.0, 0.0], np.float32))
  return wall, img, depth, dst


def test_occluder_leaves_a_disocclusion_hole_and_the_zbuffer_keeps_it_in_front():
  wall, img, depth, dst = _occluder_scene()
  out = _warp(img, depth, _cam(), dst)
  # Independent ray cast of the target view: a target pixel u sees the card where
  # u + 6 falls on it in I0, else the wall at u + 3, which I0 saw unless the card hid it.
  v, u = np.mgrid[0:H, 0:W]
  card = (v >= 12) & (v < 20) & (u + 6 >= 16) & (u + 6 < 28)
  wall_hidden = (v >= 12) & (v < 20) & (u + 3 >= 16) & (u + 3 < 28)
  expected_hole = ~card & (wall_hidden | (u + 3 >= W))
  disocclusion = expected_hole & (u + 3 < W)
  assert disocclusion.sum() == 8 * 3  # 3 columns of the card's 8 rows
  np.testing.assert_array_equal(out.hole, expected_hole)
  # The wall lands under the card's new place too; the z-buffer must keep the card.
  assert card.sum() == 8 * 12
  np.testing.assert_allclose(out.image[card], np.broadcast_to([1.0, 0.0, 0.0], (96, 3)),
                             atol=1e-5)
  np.testing.assert_allclose(out.depth[card], 2.0, rtol=1e-5)
  visible_wall = ~card & ~expected_hole
  np.testing.assert_allclose(out.image[visible_wall], wall[v, np.minimum(u + 3, W - 1)]
                             [visible_wall], atol=1e-5)
  np.testing.assert_allclose(out.depth[visible_wall], 4.0, rtol=1e-5)


def test_occluder_at_subpixel_positions_keeps_the_hole_within_a_pixel():
  wall, img, depth, _ = _occluder_scene()
  dst = camera.translate(_cam(), np.array([0.35, 0.0, 0.0], np.float32))  # 7 and 3.5 px
  out = _warp(img, depth, _cam(), dst)
  v, u = np.mgrid[0:H, 0:W]
  card = (v >= 12) & (v < 20) & (u + 0.5 + 7 > 16) & (u + 0.5 + 7 < 28)  # pixel centres
  hidden = (v >= 12) & (v < 20) & (u + 0.5 + 3.5 > 16) & (u + 0.5 + 3.5 < 28)
  expected = (~card & hidden).astype(np.uint8)
  kernel = np.ones((3, 3), np.uint8)
  grown, shrunk = cv2.dilate(expected, kernel) > 0, cv2.erode(expected, kernel) > 0
  hole = out.hole & (u + 3.5 < W - 1)  # leave out the strip I0 never framed
  assert shrunk.any() and (hole & ~grown).sum() == 0 and (shrunk & ~hole).sum() == 0
  assert (np.abs(out.image[card & ~out.hole] - [1.0, 0.0, 0.0]) < 1e-5).all()


def test_synthetic_room_translation_against_ray_traced_truth():
  room = synthetic.make_room(0)
  src = synthetic.default_camera(160, 90)   # the shape of tests/synthetic_test.py
  dst = camera.translate(camera.rotate_yaw(src, -5.0), np.array([0.2, 0.05, 0.15], np.float32))
  img, depth = synthetic.render_view(room, src)
  truth, truth_depth = synthetic.render_view(room, dst)
  out = depth_warp.warp_depth_2d(img, depth, src, dst, rel_tol=TOL)
  assert 0.005 < out.hole.mean() < 0.2
  ok = cv2.erode((~out.hole).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
  psnr = -10 * np.log10(np.mean((out.image - truth)[ok] ** 2))
  assert psnr > 28.0, psnr
  rel = np.abs(out.depth - truth_depth) / truth_depth
  # (The ceiling seen at a grazing angle changes depth ~2 % per pixel there: blending a
  # pixel's neighbours leaves errors of that size on a few rows.)
  assert np.median(rel[ok]) < 0.002 and np.mean(rel[ok] < 0.02) > 0.9


def test_bad_inputs():
  with pytest.raises(ValueError, match="do not match"):
    _warp(_texture()[:-1], np.ones((H, W), np.float32), _cam(), _cam())
  with pytest.raises(ValueError, match="rel_tol"):
    depth_warp.warp_depth_2d(_texture(), np.ones((H, W), np.float32), _cam(), _cam(),
                             rel_tol=-1.0)


def test_fill_hole_depth_gives_a_disocclusion_the_depth_behind_it():
  _, img, depth, dst = _occluder_scene()
  out = _warp(img, depth, _cam(), dst)
  filled = depth_warp.fill_hole_depth(out.depth, out.hole)
  np.testing.assert_array_equal(filled[~out.hole], out.depth[~out.hole])
  v, u = np.mgrid[0:H, 0:W]
  # The disoccluded wall (right of the card's new place) and the unframed strip: the wall.
  np.testing.assert_allclose(filled[out.hole], 4.0, rtol=1e-5)
  assert out.hole[(v >= 12) & (v < 20) & (u < W - 3)].sum() == 24


def test_fill_hole_depth_takes_the_farthest_neighbour_in_four_directions():
  d = np.array([[1.0, 0.0, 3.0],
                [0.0, 0.0, 0.0],
                [2.0, 0.0, np.nan]], np.float32)
  filled = depth_warp.fill_hole_depth(d, np.zeros_like(d, bool))
  # (0,1): left 1, right 3 -> 3. (1,0): up 1, down 2 -> 2. (1,1): nothing in its row or
  # column -> 0. (1,2): up 3. (2,1): left 2. (2,2): up 3, left 2 -> 3.
  np.testing.assert_array_equal(filled, [[1, 3, 3], [2, 0, 3], [2, 2, 3]])
  hole = np.zeros((3, 3), bool)
  hole[0, 0] = True  # a hole over a valid depth is filled too
  assert depth_warp.fill_hole_depth(d, hole)[0, 0] == 3.0


def test_upsampled_source_closes_the_cracks_of_a_large_target():
  """A target 2.5x the source's size cracks a direct splat (past the tent's 2x); the
  source upsampled by 3 (image bilinear, depth nearest, intrinsics resized) lands whole
  and is the bilinear resize of the image at the same pose."""
  img = _texture(5)
  depth = np.full((H, W), 2.0, np.float32)
  depth[8:20, 10:30] = 1.2  # a near block: upsampling must not invent depths between
  src = _cam()
  big = camera.resize(src, int(2.5 * W), int(2.5 * H))
  direct = _warp(img, depth, src, big)
  assert direct.hole.mean() > 0.1  # cracks everywhere
  up_img, up_depth, up_cam = depth_warp.upsampled_source(img, depth, src, big)
  assert up_img.shape == (3 * H, 3 * W, 3) and up_depth.shape == (3 * H, 3 * W)
  assert set(np.unique(up_depth)) == {np.float32(1.2), np.float32(2.0)}
  assert float(up_cam.fx) == pytest.approx(3 * F) and up_cam.width == 3 * W
  out = _warp(up_img, up_depth, up_cam, big)
  assert not out.hole.any()
  expected = cv2.resize(img, (big.width, big.height), interpolation=cv2.INTER_LINEAR)
  inner = (slice(2, -2), slice(2, -2))  # the resize's edge replication differs at the rim
  err = np.mean((out.image[inner] - expected[inner]) ** 2)
  assert -10 * np.log10(err) > 35.0
  # A target no larger than the source: returned as given.
  same = depth_warp.upsampled_source(img, depth, src, camera.rotate_yaw(src, 5.0))
  assert same[0] is not None and same[2] is src and same[1].shape == (H, W)
