"""R0's supersampled colour fit (fd_jax.completion.colour_fit): what it changes, what it
leaves, that it makes views between pixel centres closer to the truth, its config checks."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from fd_jax.completion import colour_fit, merge, predictor
from fd_jax.errors import UserError
from fd_jax.evaluation import metrics
from fd_jax.splatting import camera, rasterizer

W, H, F, Z = 48, 32, 40.0, 2.0


def _texture(x, y):
  """A smooth texture with periods of 3.5-7 px (pixel-centre coordinates x, y)."""
  return np.stack([0.5 + 0.3 * np.sin(2 * np.pi * x / 5.0 + 0.4 * y),
                   0.5 + 0.3 * np.cos(2 * np.pi * y / 3.5 + 0.2 * x),
                   0.5 + 0.2 * np.sin(2 * np.pi * (x + y) / 7.0)], -1).astype(np.float32)


def _plane(shift_px=0.0):
  """The texture on a fronto-parallel plane at Z m, seen by a camera moved sideways so
  that the plane shifts by `shift_px` pixels to the left: I0 at shift 0."""
  v, u = np.meshgrid(np.arange(H) + 0.5, np.arange(W) + 0.5, indexing="ij")
  return _texture(u + shift_px, v)


def _setup(sh_degree=0):
  cam = camera.make_camera(fx=F, fy=F, cx=W / 2, cy=H / 2, width=W, height=H)
  image = _plane()
  depth = np.full((H, W), Z, np.float32)
  p = predictor.GeometricPredictor(scale_factor=0.25, opacity=0.99, second_layer=True,
                                   second_layer_opacity=0.99, second_layer_scale_factor=0.5,
                                   sh_degree=sh_degree)
  return cam, image, merge.to_world(p(image, depth, cam), cam)


def _settings(iters=30, supersample=2, turn_deg=0.0):
  return colour_fit.ColourFit(iters=iters, supersample=supersample, interpolation="cubic",
                              turn_deg=turn_deg,
                              lr=2e-2, eps2d=0.1,
                              tile_size=4, background=(0.0, 0.0, 0.0))


def _psnr(scene, cam, truth):
  inner = np.zeros((H, W), bool)
  inner[3:-3, 3:-3] = True  # away from the image border (the shift uncovers a column)
  rgb = np.asarray(rasterizer.render(scene, cam, eps2d=0.1, tile_size=4).rgb)
  return float(metrics.psnr(rgb, truth, inner))


def test_the_fit_brings_views_between_pixel_centres_closer_to_the_truth():
  cam, image, scene = _setup()
  fitted, losses = colour_fit.fit_colours(scene, cam, image, _settings())
  assert losses.shape == (30,) and losses[-1] < 0.5 * losses[0]
  for shift in (0.5, 0.3):
    moved = camera.translate(cam, jnp.array([shift * Z / F, 0.0, 0.0]))
    before, after = _psnr(scene, moved, _plane(shift)), _psnr(fitted, moved, _plane(shift))
    assert after > before + 2.0, (shift, before, after)
  # ... and the render at I0 itself closer to I0.
  assert _psnr(fitted, cam, image) > _psnr(scene, cam, image) + 3.0
  # Bicubic is the better interpolant of this smooth texture, and the fit follows it.
  linear, _ = colour_fit.fit_colours(
      scene, cam, image, dataclasses.replace(_settings(), interpolation="linear"))
  moved = camera.translate(cam, jnp.array([0.5 * Z / F, 0.0, 0.0]))
  assert _psnr(fitted, moved, _plane(0.5)) > _psnr(linear, moved, _plane(0.5)) + 1.0


@pytest.mark.parametrize("sh_degree", [0, 1])
def test_only_the_dc_colour_changes(sh_degree):
  cam, image, scene = _setup(sh_degree)
  fitted, _ = colour_fit.fit_colours(scene, cam, image, _settings(iters=5))
  for name in ("means", "quats", "log_scales", "opacity_logits", "valid"):
    np.testing.assert_array_equal(np.asarray(getattr(fitted, name)),
                                  np.asarray(getattr(scene, name)), err_msg=name)
  np.testing.assert_array_equal(np.asarray(fitted.sh[:, 1:]), np.asarray(scene.sh[:, 1:]))
  assert float(jnp.abs(fitted.sh[:, 0] - scene.sh[:, 0]).max()) > 1e-3
  assert fitted.sh_degree == sh_degree


def test_zero_iterations_return_the_scene_as_it_was():
  cam, image, scene = _setup()
  same, losses = colour_fit.fit_colours(scene, cam, image, _settings(iters=0))
  assert same is scene and losses.shape == (0,)


def test_an_image_of_another_size_is_an_error():
  cam, image, scene = _setup()
  with pytest.raises(ValueError, match=r"image \(32, 47, 3\) does not match the 48x32"):
    colour_fit.fit_colours(scene, cam, image[:, :47], _settings())


@pytest.mark.parametrize("field,bad,message", [
    ("iters", -1, r"r0_fit.iters=-1 must be an integer >= 0"),
    ("supersample", 1, r"r0_fit.supersample=1 must be an integer >= 2"),
    ("lr", 0.0, r"r0_fit.lr=0.0 must be a positive number"),
    ("turn_deg", -1.0, r"r0_fit.turn_deg=-1.0 must be a number of degrees in \[0, 10\]"),
    ("interpolation", "nearest", r"r0_fit.interpolation='nearest' is unknown; use cubic or "
     r"linear"),
])
def test_bad_settings_are_user_errors(field, bad, message):
  from configs import default  # pylint: disable=g-import-not-at-top
  from fd_jax.completion import pipeline  # pylint: disable=g-import-not-at-top
  c = default.get_config()
  c.r0_fit[field] = bad
  with pytest.raises(UserError, match=message):
    pipeline.validate_config(c)


def test_initial_scene_fits_by_default_and_not_when_off():
  from configs import default  # pylint: disable=g-import-not-at-top
  from fd_jax.completion import stages  # pylint: disable=g-import-not-at-top
  cam, image, _ = _setup()

  @dataclasses.dataclass
  class View:
    image: np.ndarray
    depth: np.ndarray
    camera: camera.Camera

  view = View(image, np.full((H, W), Z, np.float32), cam)
  c = default.get_config()
  fitted, _ = stages.initial_scene(c, view, stages.make_predictor(c))
  c.r0_fit.iters = 0
  raw, _ = stages.initial_scene(c, view, stages.make_predictor(c))
  np.testing.assert_array_equal(np.asarray(fitted.means), np.asarray(raw.means))
  assert _psnr(fitted, cam, image) > _psnr(raw, cam, image) + 3.0


def test_the_same_inputs_are_fitted_once_per_process():
  cam, image, scene = _setup()
  first = colour_fit.fit_colours(scene, cam, image, _settings(iters=3))
  assert colour_fit.fit_colours(scene, cam, image, _settings(iters=3)) is first
  again = colour_fit.fit_colours(scene, cam, image, _settings(iters=3), memo=False)
  assert again is not first
  np.testing.assert_allclose(np.asarray(again[0].sh), np.asarray(first[0].sh), atol=1e-6)
  # Any other input is another fit: the image, the settings.
  other = colour_fit.fit_colours(scene, cam, image[::-1].copy(), _settings(iters=3))
  assert float(jnp.abs(other[0].sh - first[0].sh).max()) > 1e-3
  assert colour_fit.fit_colours(scene, cam, image, _settings(iters=4))[1].shape == (4,)
  assert len(colour_fit._MEMO) <= colour_fit.MEMO_SIZE  # pylint: disable=protected-access


def _rotated_truth(cam, dst):
  """The texture plane seen from `dst` (I0's camera rotated), and where it lies 4 px inside
  I0's frame."""
  v, u = np.meshgrid(np.arange(H) + 0.5, np.arange(W) + 0.5, indexing="ij")
  k = np.asarray(cam.K, np.float64)
  rays = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)], -1)
  d = rays @ np.asarray(dst.viewmat, np.float64)[:3, :3]  # into I0's frame (R^T d)
  x = k[0, 0] * d[..., 0] / d[..., 2] + k[0, 2]
  y = k[1, 1] * d[..., 1] / d[..., 2] + k[1, 2]
  return _texture(x, y), (x > 4) & (x < W - 4) & (y > 4) & (y < H - 4)


def test_turned_views_fit_the_tie_order_both_ways():
  """A plane facing I0: its Gaussians tie in depth, and colours fitted at I0's camera suit
  one yaw direction (measured 29.3 dB at +5 against 25.9 at -5); two views yawed by +-1
  degree balance them (27.5 / 27.9)."""
  cam, image, scene = _setup()
  psnr = {}
  for turn in (0.0, 1.0):
    fitted, _ = colour_fit.fit_colours(scene, cam, image, _settings(turn_deg=turn))
    for a in (-5.0, 5.0):
      dst = camera.rotate_yaw(cam, a)
      truth, inside = _rotated_truth(cam, dst)
      rgb = np.asarray(rasterizer.render(fitted, dst, eps2d=0.1, tile_size=4).rgb)
      psnr[turn, a] = float(metrics.psnr(rgb, truth, inside))
  assert abs(psnr[0.0, 5.0] - psnr[0.0, -5.0]) > 2.0, psnr
  assert abs(psnr[1.0, 5.0] - psnr[1.0, -5.0]) < 1.0, psnr
  assert min(psnr[1.0, 5.0], psnr[1.0, -5.0]) > min(psnr[0.0, 5.0], psnr[0.0, -5.0]) + 1.0
