"""Tests of fd_jax.completion.reproject.backward_warp against independent warps."""

import cv2
import jax
import numpy as np

from fd_jax.completion import predictor, reproject
from fd_jax.splatting import camera

W, H = 48, 32


def _cam(**kw):
  return camera.make_camera(fx=40.0, fy=42.0, cx=W / 2 + 0.3, cy=H / 2 - 0.2, width=W,
                            height=H, **kw)


def _texture(seed=0):
  rng = np.random.default_rng(seed)
  img = rng.uniform(size=(H // 4, W // 4, 3)).astype(np.float32)
  return cv2.resize(img, (W, H), interpolation=cv2.INTER_CUBIC).clip(0, 1)


def test_identity_warp_returns_the_source():
  img, depth = _texture(), np.full((H, W), 2.0, np.float32)
  warped, valid = reproject.backward_warp(img, depth, _cam(), depth, _cam())
  valid = np.asarray(valid)
  assert valid.mean() > 0.9
  np.testing.assert_allclose(np.asarray(warped)[valid], img[valid], atol=1e-5)


def test_pure_rotation_matches_an_opencv_homography_warp():
  img = _texture(1)
  src = _cam()
  dst = camera.rotate_yaw(src, 7.0)
  # A sphere of radius 3 about the centre: the same surface in both views.
  rays = np.asarray(predictor.pixel_rays(src))
  depth = (3.0 / np.linalg.norm(rays, axis=-1)).astype(np.float32)
  warped, valid = reproject.backward_warp(img, depth, src, depth, dst, cubic=False)
  # Independent: the homography K R^T K^-1 maps target pixels to source pixels.
  k = np.asarray(src.K, np.float64)
  r = np.asarray(dst.viewmat, np.float64)[:3, :3]
  hom = k @ r.T @ np.linalg.inv(k)
  ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
  p = np.stack([xs + 0.5, ys + 0.5, np.ones_like(xs)], -1) @ hom.T
  u = (p[..., 0] / p[..., 2] - 0.5).astype(np.float32)
  v = (p[..., 1] / p[..., 2] - 0.5).astype(np.float32)
  expected = cv2.remap(img, u, v, cv2.INTER_LINEAR)
  valid = np.asarray(valid)
  assert 0.5 < valid.mean() < 1.0  # the part turned away from I0 is invalid
  inside = (u >= 0.01) & (u <= W - 1.01) & (v >= 0.01) & (v <= H - 1.01)
  assert valid[inside].all() and not valid[(u < -0.01) | (u > W - 0.99)].any()
  np.testing.assert_allclose(np.asarray(warped)[valid], expected[valid], atol=2e-3)


def test_cubic_interpolation_reproduces_quadratic_images_exactly():
  # Catmull-Rom is exact for polynomials of degree <= 2; bilinear is not.
  ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
  def quad(x, y):
    return np.stack([1e-3 * (x - 24) ** 2 + 0.2, 1e-3 * (y - 16) ** 2 + 3e-4 * x * y + 0.1,
                     0.01 * x + 0.3], -1)
  img = quad(xs, ys).astype(np.float32)
  src = _cam()
  dst = camera.rotate_yaw(src, 4.0)
  rays = np.asarray(predictor.pixel_rays(src))
  depth = (3.0 / np.linalg.norm(rays, axis=-1)).astype(np.float32)
  k = np.asarray(src.K, np.float64)
  hom = k @ np.asarray(dst.viewmat, np.float64)[:3, :3].T @ np.linalg.inv(k)
  p = np.stack([xs + 0.5, ys + 0.5, np.ones_like(xs)], -1) @ hom.T
  u, v = p[..., 0] / p[..., 2] - 0.5, p[..., 1] / p[..., 2] - 0.5
  truth = quad(u, v)
  interior = (u >= 1.01) & (u <= W - 2.01) & (v >= 1.01) & (v <= H - 2.01)
  # (The sphere's z changes ~1 % per pixel at this wide field of view: loosen the
  # depth test so the whole 4x4 neighbourhood counts as one surface.)
  cubic, valid = reproject.backward_warp(img, depth, src, depth, dst, cubic=True, rel_tol=0.1)
  linear, _ = reproject.backward_warp(img, depth, src, depth, dst, cubic=False, rel_tol=0.1)
  assert np.asarray(valid)[interior].all()
  err_cubic = np.abs(np.asarray(cubic) - truth)[interior].max()
  err_linear = np.abs(np.asarray(linear) - truth)[interior].max()
  # (float32 coordinates leave a few 1e-5 of error even for the exact method)
  assert err_cubic < 0.3 * err_linear and err_linear > 1e-4


def test_translation_shifts_a_fronto_parallel_plane_by_its_disparity():
  img = _texture(2)
  z, baseline = 2.0, 0.1
  src = _cam()
  dst = camera.translate(src, np.array([baseline, 0.0, 0.0], np.float32))
  depth = np.full((H, W), z, np.float32)
  warped, valid = reproject.backward_warp(img, depth, src, depth, dst)
  shift = 40.0 * baseline / z  # = 2 px: target pixel u sees source pixel u + 2
  valid = np.asarray(valid)
  np.testing.assert_allclose(np.asarray(warped)[:, :-3][valid[:, :-3]],
                             img[:, 2:-1][valid[:, :-3]], atol=1e-4)
  assert not valid[:, -int(shift):].any()  # beyond the source's right border


def test_occluded_and_inconsistent_pixels_are_invalid():
  img = _texture(3)
  src = _cam()
  src_depth = np.full((H, W), 4.0, np.float32)
  src_depth[:, : W // 2] = 1.0  # a near object on the left of the source view
  dst_depth = np.full((H, W), 4.0, np.float32)  # the target sees the far wall there
  warped, valid = reproject.backward_warp(img, src_depth, src, dst_depth, src)
  valid = np.asarray(valid)
  assert not valid[:, : W // 2].any()  # I0 saw something else in front
  assert valid[:, W // 2 + 1:].all()
  assert not np.asarray(warped)[:, : W // 2].any()
  zero = np.zeros((H, W), np.float32)
  assert not np.asarray(reproject.backward_warp(img, src_depth, src, zero, src)[1]).any()


def test_jit_matches_eager():
  img, depth = _texture(4), np.full((H, W), 2.5, np.float32)
  dst = camera.rotate_yaw(_cam(), -5.0)
  eager = reproject.backward_warp(img, depth, _cam(), depth, dst)
  jitted = jax.jit(reproject.backward_warp)(img, depth, _cam(), depth, dst)
  np.testing.assert_allclose(np.asarray(jitted[0]), np.asarray(eager[0]), atol=1e-6)
  np.testing.assert_array_equal(np.asarray(jitted[1]), np.asarray(eager[1]))


def test_rotation_homography_maps_projections_of_3d_points():
  src = _cam()
  dst = camera.make_camera(fx=55.0, fy=50.0, cx=30.0, cy=20.0, width=60, height=40)
  dst = camera.rotate_yaw(dst, 12.0)
  h = reproject.rotation_homography(src, dst)
  rng = np.random.default_rng(0)
  pts = rng.uniform([-1, -1, 2], [1, 1, 6], (20, 3))  # world = src camera frame

  def pixels(cam):  # our convention: pixel (u, v) has its centre at (u + 0.5, v + 0.5)
    v = np.asarray(cam.viewmat, np.float64)
    x = (np.asarray(cam.K, np.float64) @ (v[:3, :3] @ pts.T + v[:3, 3:])).T
    return x[:, :2] / x[:, 2:] - 0.5  # OpenCV: centre of pixel i at i

  p0 = np.concatenate([pixels(src), np.ones((20, 1))], 1)
  p1 = (h @ p0.T).T
  np.testing.assert_allclose(p1[:, :2] / p1[:, 2:], pixels(dst), atol=1e-9)
  with np.testing.assert_raises(ValueError):
    reproject.rotation_homography(src, camera.translate(src, [0.1, 0.0, 0.0]))


def test_warp_rotation_of_a_real_photograph():
  skimage_data = __import__("pytest").importorskip("skimage.data")
  image = skimage_data.chelsea().astype(np.float32) / 255.0  # 300 x 451, a real photograph
  h, w = image.shape[:2]
  cam = camera.make_camera(fx=0.7 * w, fy=0.7 * w, cx=w / 2, cy=h / 2, width=w, height=h)
  same, seen = reproject.warp_rotation(image, cam, cam)
  assert seen[2:-2, 2:-2].all() and not seen[:2].any() and not seen[:, -2:].any()
  np.testing.assert_allclose(same[seen], image[seen], atol=1e-5)  # the identity
  there, seen1 = reproject.warp_rotation(image, cam, camera.rotate_yaw(cam, 10.0))
  back, seen2 = reproject.warp_rotation(there, camera.rotate_yaw(cam, 10.0), cam)
  ok = seen2 & cv2.erode(seen2.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
  assert seen1[5:-5, 5:w // 2].all() and not seen1[:, -1].any()  # new content on the right
  err = np.sqrt(np.mean((back[ok] - image[ok]) ** 2))
  assert -20 * np.log10(err) > 33  # there and back: two bicubic resamplings


def test_unseen_by_is_what_the_earlier_views_do_not_see():
  """Yaw +10 from I0 (70 deg hfov): the unseen pixels are the right strip (from the column
  where I0's right edge lands) and, through perspective, the top and bottom corners
  beside it: the complement of the exact homography warp's coverage."""
  f = camera.fx_from_hfov(70.0, 160)
  cam0 = camera.make_camera(fx=f, fy=f, cx=80.0, cy=45.0, width=160, height=90)
  cam = camera.rotate_yaw(cam0, 10.0)
  assert not reproject.unseen_by([cam], cam).any()
  unseen = reproject.unseen_by([cam0], cam)
  d = np.asarray(cam.viewmat)[:3, :3] @ np.array([80.0 / f, 0.0, 1.0])  # I0's right edge
  first = int(np.ceil(f * d[0] / d[2] + 80.0 - 0.5))
  row = unseen[45]
  assert row[first:].all() and not row[:first].any()
  # The warp's `seen` keeps 2 px from I0's edge (its bicubic support): a 2-3 px wider
  # complement.
  _, seen = reproject.warp_rotation(np.zeros((90, 160, 3), np.float32), cam0, cam)
  assert not (unseen & seen).any()
  grown = cv2.dilate(unseen.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
  assert not (~seen & ~grown)[3:-3, 3:-3].any()  # (and I0's own 2 px border)
  # Seen by I0 and by yaw +20 together: only slivers of yaw +10's corners are left.
  both = reproject.unseen_by([cam0, camera.rotate_yaw(cam0, 20.0)], cam)
  assert both.sum() < 0.05 * unseen.sum() and not both[10:-10].any()
