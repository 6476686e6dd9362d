"""Tests for fd_jax.splatting.camera: construction, poses (yaw, translation) and intrinsics updates."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_rasterizer as ref
from scipy.spatial.transform import Rotation

from fd_jax.splatting import camera as cam

W, H = 64, 48


def _viewmat(rot, centre):
  """World-to-camera matrix of a camera with rotation `rot` and world centre `centre`."""
  v = np.eye(4)
  v[:3, :3] = rot
  v[:3, 3] = -rot @ np.asarray(centre, float)
  return v


def _posed_camera(seed=0, **kw):
  rot = Rotation.random(random_state=seed).as_matrix()
  centre = np.random.default_rng(seed).normal(size=3)
  args = dict(fx=50.0, fy=55.0, cx=31.0, cy=25.0, width=W, height=H)
  args.update(kw)
  return cam.make_camera(viewmat=_viewmat(rot, centre), **args), rot, centre


def _to_cam(camera, points):
  v = np.asarray(camera.viewmat, np.float64)
  return np.asarray(points, np.float64) @ v[:3, :3].T + v[:3, 3]


def _project(camera, points):
  """Continuous pixel coordinates [N, 2] of world points (numpy, float64)."""
  p = _to_cam(camera, points)
  k = np.asarray(camera.K, np.float64)
  return np.stack([k[0, 0] * p[:, 0] / p[:, 2] + k[0, 2],
                   k[1, 1] * p[:, 1] / p[:, 2] + k[1, 2]], -1)


def _points_in_front(camera, n=50, seed=1):
  """World points that are 1..5 m in front of `camera`, spread over the image."""
  rng = np.random.default_rng(seed)
  z = rng.uniform(1.0, 5.0, n)
  p_cam = np.stack([rng.uniform(-0.5, 0.5, n) * z, rng.uniform(-0.4, 0.4, n) * z, z], -1)
  v = np.asarray(camera.viewmat, np.float64)
  return (p_cam - v[:3, 3]) @ v[:3, :3]  # R^T (p - t)


# --- construction -------------------------------------------------------------------


def test_make_camera_defaults_and_types():
  """Identity pose by default, float32 leaves, int width/height."""
  c = cam.make_camera(fx=100, fy=90, cx=32, cy=24.5, width=W, height=H)
  np.testing.assert_array_equal(c.viewmat, np.eye(4))
  assert c.viewmat.dtype == jnp.float32 and c.fx.dtype == jnp.float32
  assert (c.width, c.height) == (W, H)
  assert isinstance(c.width, int) and isinstance(c.height, int)
  np.testing.assert_array_equal(c.camera_center, np.zeros(3))


@pytest.mark.parametrize("kw", [
    dict(width=0), dict(height=0), dict(width=-5), dict(height=-1),
    dict(viewmat=np.eye(3)), dict(viewmat=np.eye(4)[:3]),
])
def test_make_camera_validation(kw):
  """Non-positive size and a viewmat that is not 4x4 raise ValueError."""
  args = dict(fx=10.0, fy=10.0, cx=5.0, cy=5.0, width=W, height=H)
  args.update(kw)
  with pytest.raises(ValueError):
    cam.make_camera(**args)


def test_K():
  """K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], also under jit."""
  c = cam.make_camera(fx=100, fy=90, cx=32, cy=24.5, width=W, height=H)
  want = np.array([[100, 0, 32], [0, 90, 24.5], [0, 0, 1]], np.float32)
  np.testing.assert_array_equal(c.K, want)
  np.testing.assert_array_equal(jax.jit(lambda c: c.K)(c), want)


def test_camera_center():
  """camera_center = -R^T t recovers the centre used to build the pose."""
  for seed in range(3):
    c, _, centre = _posed_camera(seed)
    np.testing.assert_allclose(c.camera_center, centre, atol=1e-5)
    np.testing.assert_allclose(c.camera_center, ref.camera_centre(c.viewmat), atol=1e-6)


def test_pytree_width_height_static():
  """Five array leaves; width/height are static, so a new size retraces."""
  c = cam.make_camera(fx=10, fy=10, cx=5, cy=5, width=W, height=H)
  assert len(jax.tree_util.tree_leaves(c)) == 5
  traces = []

  @jax.jit
  def f(c):
    traces.append((c.width, c.height))
    return c.fx * c.width

  assert float(f(c)) == 10 * W
  f(cam.make_camera(fx=20, fy=10, cx=5, cy=5, width=W, height=H))
  assert traces == [(W, H)]
  assert float(f(cam.resize(c, 2 * W, H))) == 20 * 2 * W
  assert traces == [(W, H), (2 * W, H)]


# --- yaw ----------------------------------------------------------------------------


def test_yaw_matrix_is_rotation_about_y():
  """A proper rotation fixing the y axis; equals scipy's rotation by -angle about y."""
  for angle in (-170.0, -30.0, 0.0, 12.5, 90.0):
    m = np.asarray(cam.yaw_matrix(angle), np.float64)
    np.testing.assert_allclose(m[3], [0, 0, 0, 1])
    np.testing.assert_allclose(m[:3, 3], 0)
    r = m[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-6)
    np.testing.assert_allclose(r[:, 1], [0, 1, 0], atol=1e-7)
    np.testing.assert_allclose(
        r, Rotation.from_euler("y", -angle, degrees=True).as_matrix(), atol=1e-6)


def test_positive_yaw_turns_toward_plus_x():
  """After a positive yaw, points move left in the image; right-side content enters."""
  c = cam.make_camera(fx=50, fy=50, cx=W / 2, cy=H / 2, width=W, height=H)
  ahead = np.array([[0.0, 0.0, 5.0]])
  right = np.array([[1.0, 0.3, 4.0]])  # right of the image centre
  beyond = np.array([[3.0, 0.0, 4.0]])  # u = 32 + 37.5 > W: outside on the right
  y = cam.rotate_yaw(c, 10.0)
  u_ahead, u_right, u_beyond = (_project(y, p)[0, 0] for p in (ahead, right, beyond))
  assert _to_cam(y, ahead)[0, 0] < 0 and u_ahead < W / 2
  assert W / 2 < u_right < _project(c, right)[0, 0]
  assert _project(c, beyond)[0, 0] > W and 0 < u_beyond < W
  # Straight-ahead point lands at x = -z sin(a).
  np.testing.assert_allclose(_to_cam(y, ahead)[0],
                             [-5 * math.sin(math.radians(10)), 0, 5 * math.cos(math.radians(10))],
                             atol=1e-5)
  # Negative yaw is the mirror image.
  assert _project(cam.rotate_yaw(c, -10.0), ahead)[0, 0] > W / 2


def test_yaw_composes_additively():
  """yaw(a) then yaw(b) == yaw(a + b); yaw(a) then yaw(-a) is the identity."""
  c, _, _ = _posed_camera(3)
  ab = cam.rotate_yaw(cam.rotate_yaw(c, 25.0), -60.0)
  np.testing.assert_allclose(ab.viewmat, cam.rotate_yaw(c, -35.0).viewmat, atol=1e-5)
  back = cam.rotate_yaw(cam.rotate_yaw(c, 40.0), -40.0)
  np.testing.assert_allclose(back.viewmat, c.viewmat, atol=1e-5)


def test_yaw_rotates_about_own_centre_and_y_axis():
  """For a non-trivial pose: centre and camera y axis are fixed; forward turns toward right."""
  c, rot, centre = _posed_camera(4)
  angle = 33.0
  y = cam.rotate_yaw(c, angle)
  np.testing.assert_allclose(y.camera_center, centre, atol=1e-5)
  assert (y.width, y.height) == (c.width, c.height)
  r_new = np.asarray(y.viewmat[:3, :3], np.float64)
  # Rows of R are the camera axes in world coordinates.
  np.testing.assert_allclose(r_new[1], rot[1], atol=1e-5)
  a = math.radians(angle)
  np.testing.assert_allclose(r_new[2], math.cos(a) * rot[2] + math.sin(a) * rot[0], atol=1e-5)
  np.testing.assert_allclose(r_new[0], math.cos(a) * rot[0] - math.sin(a) * rot[2], atol=1e-5)


def test_rotate_yaw_under_jit_and_grad():
  """rotate_yaw works with a traced angle and has a finite gradient."""
  c = cam.make_camera(fx=50, fy=50, cx=W / 2, cy=H / 2, width=W, height=H)

  def u_of(angle):
    v = cam.rotate_yaw(c, angle).viewmat
    p = v[:3, :3] @ jnp.array([0.0, 0.0, 5.0]) + v[:3, 3]
    return c.fx * p[0] / p[2] + c.cx

  u, du = jax.jit(jax.value_and_grad(u_of))(jnp.float32(10.0))
  np.testing.assert_allclose(u, W / 2 - 50 * math.tan(math.radians(10)), rtol=1e-5)
  # du/dangle = -fx / cos^2(a) * pi / 180.
  np.testing.assert_allclose(du, -50 / math.cos(math.radians(10)) ** 2 * math.pi / 180,
                             rtol=1e-4)


# --- translation --------------------------------------------------------------------


def test_translate_moves_centre_by_rotated_offset():
  """The centre moves by R^T offset; camera-space points move by -offset."""
  c, rot, centre = _posed_camera(5)
  offset = np.array([0.3, -0.7, 1.2])
  t = cam.translate(c, offset)
  np.testing.assert_allclose(t.camera_center, centre + rot.T @ offset, atol=1e-5)
  np.testing.assert_allclose(t.viewmat[:3, :3], c.viewmat[:3, :3])
  pts = _points_in_front(c, 10)
  np.testing.assert_allclose(_to_cam(t, pts), _to_cam(c, pts) - offset, atol=1e-5)


def test_move_backward():
  """move_backward(d): centre moves d along the camera's -z, points get z + d."""
  c, rot, centre = _posed_camera(6)
  b = cam.move_backward(c, 1.5)
  np.testing.assert_allclose(b.camera_center, centre - 1.5 * rot[2], atol=1e-5)
  pts = _points_in_front(c, 10)
  np.testing.assert_allclose(_to_cam(b, pts), _to_cam(c, pts) + [0, 0, 1.5], atol=1e-5)
  # Moving back shrinks the projection toward the principal point.
  off_c = np.abs(_project(c, pts) - [31.0, 25.0])
  off_b = np.abs(_project(b, pts) - [31.0, 25.0])
  assert np.all(off_b <= off_c + 1e-9)


# --- intrinsics updates -------------------------------------------------------------


@pytest.mark.parametrize("new_w,new_h", [(128, 96), (32, 24), (100, 30)])
def test_resize_scales_continuous_coords(new_w, new_h):
  """A point projected with the resized intrinsics lands at (sx u, sy v)."""
  c, _, _ = _posed_camera(7)
  r = cam.resize(c, new_w, new_h)
  assert (r.width, r.height) == (new_w, new_h)
  np.testing.assert_array_equal(r.viewmat, c.viewmat)
  pts = _points_in_front(c)
  scale = np.array([new_w / W, new_h / H])
  np.testing.assert_allclose(_project(r, pts), _project(c, pts) * scale, rtol=1e-5, atol=1e-4)
  # Continuous coordinates span [0, W], so the principal point scales with no offset.
  np.testing.assert_allclose([float(r.cx), float(r.cy)], [31.0 * new_w / W, 25.0 * new_h / H],
                             rtol=1e-6)


def test_resize_round_trip():
  c, _, _ = _posed_camera(8)
  back = cam.resize(cam.resize(c, 3 * W, 2 * H), W, H)
  for name in ("fx", "fy", "cx", "cy"):
    np.testing.assert_allclose(getattr(back, name), getattr(c, name), rtol=1e-6)


def test_crop_shifts_by_offset():
  """u' = u - left, v' = v - top; size is the crop size."""
  c, _, _ = _posed_camera(9)
  k = cam.crop(c, 5, 7, 40, 30)
  assert (k.width, k.height) == (40, 30)
  np.testing.assert_array_equal(k.viewmat, c.viewmat)
  pts = _points_in_front(c)
  np.testing.assert_allclose(_project(k, pts), _project(c, pts) - [5, 7], atol=1e-4)
  np.testing.assert_allclose([k.fx, k.fy], [c.fx, c.fy])
  full = cam.crop(c, 0, 0, W, H)
  np.testing.assert_allclose(full.K, c.K)


@pytest.mark.parametrize("box", [
    (-1, 0, 10, 10), (0, -1, 10, 10), (60, 0, 5, 10), (0, 40, 10, 9), (0, 0, W + 1, H),
])
def test_crop_outside_raises(box):
  c, _, _ = _posed_camera(9)
  with pytest.raises(ValueError):
    cam.crop(c, *box)


@pytest.mark.parametrize("op", ["crop_neg_width", "crop_zero_height", "resize_zero",
                                "pad_negative"])
def test_non_positive_sizes_raise(op):
  """Like make_camera, crop, resize and pad reject empty or negative image sizes."""
  c, _, _ = _posed_camera(9)
  with pytest.raises(ValueError):
    if op == "crop_neg_width":
      cam.crop(c, 10, 0, -5, 10)
    elif op == "crop_zero_height":
      cam.crop(c, 0, 5, 10, 0)
    elif op == "pad_negative":
      cam.pad(c, 0, -1, 0, 0)
    else:
      cam.resize(c, 0, H)


def test_pad_shifts_by_offset():
  """u' = u + left, v' = v + top; size grows by left + right, top + bottom."""
  c, _, _ = _posed_camera(10)
  p = cam.pad(c, 3, 4, 5, 6)
  assert (p.width, p.height) == (W + 8, H + 10)
  pts = _points_in_front(c)
  np.testing.assert_allclose(_project(p, pts), _project(c, pts) + [3, 4], atol=1e-4)
  # Pad then crop back is the identity on intrinsics.
  back = cam.crop(p, 3, 4, W, H)
  np.testing.assert_allclose(back.K, c.K)
  assert (back.width, back.height) == (W, H)


def test_fx_from_hfov():
  """90 degrees -> width / 2; a point on the FOV edge projects to the image edge."""
  assert cam.fx_from_hfov(90.0, 640) == pytest.approx(320.0)
  assert cam.fx_from_hfov(60.0, 100) == pytest.approx(50.0 / math.tan(math.radians(30)))
  fx = cam.fx_from_hfov(70.0, W)
  c = cam.make_camera(fx=fx, fy=fx, cx=W / 2, cy=H / 2, width=W, height=H)
  edge = np.array([[math.tan(math.radians(35)), 0.0, 1.0]])
  np.testing.assert_allclose(_project(c, edge)[0, 0], W, rtol=1e-5)
  # Narrower FOV -> longer focal length.
  assert cam.fx_from_hfov(30.0, W) > cam.fx_from_hfov(60.0, W)


@pytest.mark.parametrize("fov", [0.0, 180.0, -10.0, 200.0])
def test_fx_from_hfov_invalid(fov):
  with pytest.raises(ValueError):
    cam.fx_from_hfov(fov, 100)
