"""Unit tests of the pipeline's pure stages: masking, align, merge, predictor, metrics."""

import dataclasses

import jax

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import ndimage
from skimage.metrics import structural_similarity

from fd_jax.completion import align, masking, merge, predictor
from fd_jax.evaluation import metrics
from fd_jax.splatting import camera, rasterizer
from fd_jax.splatting import gaussians as gs


def test_dilate_matches_scipy():
  rng = np.random.default_rng(0)
  m = rng.uniform(size=(20, 31)) > 0.93
  for p in (0, 1, 3):
    want = ndimage.binary_dilation(m, np.ones((2 * p + 1,) * 2, bool)) if p else m
    np.testing.assert_array_equal(np.asarray(masking.dilate(jnp.asarray(m), pixels=p)), want)


def test_hole_mask_thresholds_alpha():
  alpha = jnp.array([[0.1, 0.6], [0.49, 0.51]])
  np.testing.assert_array_equal(np.asarray(masking.hole_mask(alpha, threshold=0.5, dilate_px=0)),
                                [[True, False], [True, False]])


@pytest.mark.parametrize("fit_shift", [False, True])
def test_align_recovers_scale_and_shift_despite_outliers(fit_shift):
  rng = np.random.default_rng(1)
  depth = rng.uniform(1, 5, (40, 50)).astype(np.float32)
  s, b = 1.7, (0.3 if fit_shift else 0.0)
  target = s * depth + b
  target[rng.uniform(size=target.shape) < 0.2] = 50.0  # 20 % gross outliers
  mask = np.ones_like(depth, bool)
  _, (s_fit, b_fit) = align.align_depth(jnp.asarray(depth), jnp.asarray(target),
                                        jnp.asarray(mask), fit_shift=fit_shift, iters=15)
  assert float(s_fit) == pytest.approx(s, rel=1e-3)
  assert float(b_fit) == pytest.approx(b, abs=1e-2)


def test_masked_median_is_nanmedian_bit_for_bit():
  """Odd and even counts, ties, NaNs, zeros, +inf, a single pixel; one shape
  (40 x 50, the align test's) so it compiles once."""
  rng = np.random.default_rng(4)
  ours = jax.jit(align.masked_median)
  theirs = jax.jit(lambda x, m: jnp.nanmedian(jnp.where(m, x, jnp.nan)))
  for trial in range(12):
    x = np.abs(rng.standard_normal((40, 50))).astype(np.float32) * 10.0 ** (trial - 6)
    if trial % 3 == 0:
      x = np.round(x, 1)  # ties, zeros
    if trial % 4 == 1:
      x[rng.uniform(size=x.shape) < 0.1] = np.nan
      x[0, :3] = np.inf
    mask = rng.uniform(size=x.shape) < rng.uniform(0.02, 1.0)
    mask.flat[trial] ^= True  # odd and even counts
    if trial == 10:
      mask[:] = False
      mask[3, 4] = True
    a, b = np.asarray(ours(x, mask)), np.asarray(theirs(x, mask))
    assert a.tobytes() == b.tobytes(), (trial, a, b)


def test_align_with_too_few_pixels_is_identity():
  d = jnp.ones((4, 4))
  _, (s, b) = align.align_depth(d, 2 * d, jnp.zeros((4, 4), bool), fit_shift=True, iters=3)
  assert (float(s), float(b)) == (1.0, 0.0)


def _camera(yaw=0.0):
  cam = camera.make_camera(fx=40.0, fy=40.0, cx=16.0, cy=12.0, width=32, height=24)
  return camera.translate(camera.rotate_yaw(cam, yaw), jnp.array([0.1, 0.0, -0.2]))


def test_predictor_places_gaussians_on_the_pixel_rays():
  cam = _camera()
  depth = jnp.full((24, 32), 2.0)
  image = jnp.asarray(np.random.default_rng(2).uniform(size=(24, 32, 3)), jnp.float32)
  scene = predictor.GeometricPredictor(sh_degree=1)(image, depth, cam)
  assert scene.capacity == 24 * 32 and scene.sh_degree == 1
  # Pixel (u=5, v=7) centre projects back onto itself.
  m = np.asarray(scene.means[7 * 32 + 5])
  assert m[2] == pytest.approx(2.0)
  assert 40 * m[0] / m[2] + 16 == pytest.approx(5.5, abs=1e-5)
  assert 40 * m[1] / m[2] + 12 == pytest.approx(7.5, abs=1e-5)
  np.testing.assert_allclose(np.asarray(gs.sh_dc_to_rgb(scene.sh[:, 0])),
                             np.asarray(image).reshape(-1, 3), atol=1e-6)
  two = predictor.GeometricPredictor(second_layer=True)(image, depth, cam)
  assert two.capacity == 2 * 24 * 32
  # The second layer sits behind, with its own footprint and opacity.
  two = predictor.GeometricPredictor(scale_factor=0.25, second_layer=True,
                                     second_layer_offset=0.05, second_layer_opacity=0.7,
                                     second_layer_scale_factor=0.5)(image, depth, cam)
  front, back = np.asarray(two.scales[:24 * 32]), np.asarray(two.scales[24 * 32:])
  np.testing.assert_allclose(back[:, :2], 2 * 1.05 * front[:, :2], rtol=1e-5)
  np.testing.assert_allclose(np.asarray(two.means[24 * 32:, 2]), 2.1, rtol=1e-6)
  np.testing.assert_allclose(np.asarray(two.opacities[24 * 32:]), 0.7, rtol=1e-5)


def _step_scene(edge_ratio):
  """A red plane at 2 m (columns < 16) beside a blue one at 4 m, one invalid pixel."""
  cam = camera.make_camera(fx=40.0, fy=40.0, cx=16.0, cy=12.0, width=32, height=24)
  depth = np.where(np.arange(32) < 16, 2.0, 4.0)[None].repeat(24, 0).astype(np.float32)
  depth[3, 5] = 0.0  # invalid
  image = np.zeros((24, 32, 3), np.float32)
  image[:, :16, 0], image[:, 16:, 2] = 1.0, 1.0
  p = predictor.GeometricPredictor(scale_factor=0.25, second_layer=True,
                                   second_layer_scale_factor=0.5,
                                   second_layer_edge_ratio=edge_ratio)
  return cam, image, p(image, depth, cam)


def test_the_second_layer_at_a_depth_edge_extends_the_background_behind_it():
  n = 24 * 32
  cam, image, scene = _step_scene(0.05)
  z = np.asarray(scene.means[n:, 2]).reshape(24, 32)
  rgb = np.asarray(gs.sh_dc_to_rgb(scene.sh[n:, 0])).reshape(24, 32, 3)
  # Column 15 (2 m) has a 4 m neighbour: its second Gaussian is that neighbour's surface
  # and colour; column 14 sees only 2 m neighbours: 5 % behind itself, its own colour.
  np.testing.assert_allclose(z[10, 15], 4.0, rtol=1e-6)
  np.testing.assert_allclose(rgb[10, 15], [0, 0, 1], atol=1e-6)
  np.testing.assert_allclose(z[10, 14], 2.1, rtol=1e-6)
  np.testing.assert_allclose(rgb[10, 14], [1, 0, 0], atol=1e-6)
  np.testing.assert_allclose(z[:, 16:], 4.2, rtol=1e-6)  # the far side has no deeper one
  valid = np.asarray(scene.valid).reshape(2, 24, 32)
  assert not valid[:, 3, 5].any() and valid.sum() == 2 * (n - 1)  # invalid stays invalid
  # At I0's camera the front layer hides it: the render is as close to I0 as without it
  # (closer: the old second layer of column 15 bled red onto column 16).
  seen = np.ones((24, 32), bool)
  seen[2:5, 4:7] = False  # the invalid pixel's own hole
  psnr = lambda s: float(metrics.psnr(np.asarray(rasterizer.render(s, cam).rgb), image, seen))
  assert psnr(scene) > psnr(_step_scene(0.0)[2]) + 1.0


def test_the_edge_layer_fills_a_disocclusion_with_the_background():
  """The camera 0.2 m to the right: the red plane moves 4 px left, the blue one 2 px, and
  columns 12-13 see the blue plane behind the red edge, which I0 did not see. Without the
  edge layer the red edge's wide second Gaussian smears red into them (column 12 red at
  alpha 0.64); with it they are mostly blue."""
  moved = lambda cam: camera.translate(cam, jnp.array([0.2, 0.0, 0.0]))
  cam, _, with_edge = _step_scene(0.05)
  _, _, without = _step_scene(0.0)
  got = rasterizer.render(with_edge, moved(cam))
  old = rasterizer.render(without, moved(cam))
  rows, strip, blue = slice(6, 18), slice(12, 14), np.array([0.0, 0.0, 1.0])
  error = lambda out: float(np.abs(np.asarray(out.rgb)[rows, strip] - blue).mean())
  assert error(got) < 0.6 * error(old)
  assert np.asarray(got.alpha)[rows, 13].min() > 0.8
  np.testing.assert_allclose(np.asarray(got.rgb)[rows, 13], np.broadcast_to(blue * 0.85, (12, 3)),
                             atol=0.06)
  # Away from the edge the two scenes render alike.
  np.testing.assert_allclose(np.asarray(got.rgb)[:, 20:], np.asarray(old.rgb)[:, 20:], atol=1e-6)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_a_bad_edge_ratio_is_a_user_error(bad):
  from configs import default  # pylint: disable=g-import-not-at-top
  from fd_jax.completion import pipeline  # pylint: disable=g-import-not-at-top
  c = default.get_config()
  c.predictor.second_layer_edge_ratio = bad
  with pytest.raises(pipeline.UserError, match="second_layer_edge_ratio=.* must be a number"):
    pipeline.validate_config(c)


@pytest.mark.parametrize("sh_degree", [0, 1])
def test_to_world_moves_means_and_rotations(sh_degree):
  """A camera-space scene rendered at identity == its world version rendered at the camera
  (with view-dependent colour: SH band 1 must turn with the scene)."""
  cam = camera.translate(_camera(yaw=20.0), jnp.array([0.3, -0.1, 0.2]))
  rng = np.random.default_rng(3)
  n = 30
  scene = gs.make_scene(
      means=np.stack([rng.uniform(-1, 1, n), rng.uniform(-0.7, 0.7, n), rng.uniform(2, 4, n)], -1),
      quats=rng.normal(size=(n, 4)), scales=rng.uniform(0.05, 0.3, (n, 3)) * [1, 0.2, 1],
      opacities=rng.uniform(0.3, 0.9, n), colors=rng.uniform(size=(n, 3)), sh_degree=sh_degree)
  if sh_degree:
    scene = dataclasses.replace(scene, sh=scene.sh.at[:, 1:].set(
        jnp.asarray(rng.normal(scale=0.8, size=(n, 3, 3)), jnp.float32)))
  at_origin = camera.make_camera(fx=40.0, fy=40.0, cx=16.0, cy=12.0, width=32, height=24)
  want = rasterizer.render(scene, at_origin)
  got = rasterizer.render(merge.to_world(scene, cam), cam)
  np.testing.assert_allclose(np.asarray(got.rgb), np.asarray(want.rgb), atol=2e-5)
  np.testing.assert_allclose(np.asarray(got.depth), np.asarray(want.depth), atol=1e-4)


def test_merge_keeps_only_hole_pixels_and_grows_capacity():
  cam = _camera()
  new = predictor.GeometricPredictor()(jnp.zeros((24, 32, 3)), jnp.full((24, 32), 2.0), cam)
  hole = np.zeros((24, 32), bool)
  hole[:, -5:] = True
  kept = merge.keep_pixels(new, jnp.asarray(hole))
  assert gs.num_valid(kept) == hole.sum()
  base = gs.compact(new, capacity=new.capacity)  # full: no free slot
  merged = merge.merge(base, kept)
  assert gs.num_valid(merged) == new.capacity + hole.sum()
  assert merged.capacity % 16384 == 0


def test_psnr_and_masked_psnr():
  a = np.zeros((4, 4, 3), np.float32)
  b = a.copy()
  b[0, 0] = 0.1
  assert float(metrics.psnr(a, b)) == pytest.approx(10 * np.log10(1 / (0.01 / 16)), rel=1e-5)
  mask = np.zeros((4, 4), bool)
  mask[0, 0] = True
  assert float(metrics.psnr(a, b, mask)) == pytest.approx(20.0, rel=1e-5)
  assert np.isnan(float(metrics.psnr(a, b, np.zeros((4, 4), bool))))


def test_ssim_matches_skimage():
  rng = np.random.default_rng(4)
  a = rng.uniform(size=(40, 48, 3)).astype(np.float32)
  b = np.clip(a + 0.1 * rng.normal(size=a.shape), 0, 1).astype(np.float32)
  want = structural_similarity(a, b, channel_axis=-1, data_range=1.0, gaussian_weights=True,
                               sigma=1.5, use_sample_covariance=False)
  # skimage averages over the full image with edge cropping of (win-1)/2 = 5 pixels, as we do.
  assert float(metrics.ssim(a, b)) == pytest.approx(want, abs=2e-3)


def _default_config():
  from configs import default  # pylint: disable=g-import-not-at-top
  return default.get_config("smoke")


def test_initial_scene_depth_sources():
  from fd_jax.completion import pipeline  # pylint: disable=g-import-not-at-top
  from fd_jax.data import inputs
  c = _default_config()
  view = inputs.load_input(c.input, [])
  predict = pipeline.make_predictor(c)
  _, depth0 = pipeline.initial_scene(c, view, predict)
  np.testing.assert_array_equal(depth0, view.depth)  # the synthetic room's true depth
  with c.unlocked():
    c.depth.input_backend, c.depth.backend, c.depth.constant = "model", "constant", 2.5
  scene, depth0 = pipeline.initial_scene(c, view, predict)  # the backend's estimate wins
  np.testing.assert_array_equal(depth0, np.full(view.depth.shape, 2.5, np.float32))
  n = depth0.size  # two layers: the sharp one on the depth, the wide one 1 % behind
  np.testing.assert_allclose(np.asarray(scene.means[:n, 2]), 2.5, rtol=1e-6)
  np.testing.assert_allclose(np.asarray(scene.means[n:, 2]),
                             2.5 * (1 + c.predictor.second_layer_offset), rtol=1e-6)
  assert c.predictor.second_layer_offset == 0.01
  pipeline.validate_config(c)
  with c.unlocked():
    c.depth.backend = "rendered"
  with pytest.raises(pipeline.UserError, match="input_backend=model .* needs a scene"):
    pipeline.validate_config(c)
  with c.unlocked():
    c.depth.input_backend = "guess"
  with pytest.raises(pipeline.UserError, match="input_backend 'guess' is unknown"):
    pipeline.validate_config(c)
