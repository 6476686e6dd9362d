"""Tests of fd_jax.splatting.rasterizer against the all-pairs numpy reference."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_rasterizer as ref
from jax import test_util as jtu

import fd_jax
from fd_jax.splatting import binning
from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import rasterizer as rast

BG = np.array([0.1, 0.2, 0.3])


def random_scene(seed, n, width, height, *, sh_degree=None, scale_range=(0.02, 0.3)):
  rng = np.random.default_rng(seed)
  z = rng.uniform(2.0, 6.0, n)
  x = rng.uniform(-0.6, 0.6, n) * z
  y = rng.uniform(-0.6, 0.6, n) * z
  means = np.stack([x, y, z], -1)
  quats = rng.normal(size=(n, 4))
  scales = np.exp(rng.uniform(*np.log(scale_range), (n, 3)))
  opacities = 1.0 / (1.0 + np.exp(-rng.normal(size=n)))
  if sh_degree is None:
    colors = rng.uniform(0.0, 1.0, (n, 3))
  else:
    colors = 0.3 * rng.normal(size=(n, (sh_degree + 1) ** 2, 3))
  viewmat = np.eye(4)
  viewmat[:3, 3] = (0.1, -0.05, 0.2)
  f = 1.2 * width
  K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
  return dict(means=means, quats=quats, scales=scales, opacities=opacities, colors=colors,
              viewmat=viewmat, K=K)


def edge_case_scene(width, height):
  """Gaussians behind the camera, on the near plane, off screen, huge, tiny, nearly
  transparent and nearly opaque, mixed with an ordinary random scene."""
  s = random_scene(7, 60, width, height)
  f = s["K"][0, 0]
  t = s["viewmat"][:3, 3]
  cam_z = lambda z: z - t[2]  # world z of a point at camera depth z (identity rotation)
  extra = [
      # (mean, scale, opacity)
      ((0.0, 0.0, cam_z(-1.0)), 0.3, 0.9),  # behind the camera
      ((0.0, 0.0, cam_z(0.0)), 0.3, 0.9),  # at the camera centre
      ((0.05, 0.0, cam_z(0.01)), 0.005, 0.9),  # exactly on the near plane
      ((0.0, 0.02, cam_z(0.0099)), 0.005, 0.9),  # just in front of it: culled
      ((50.0, 0.0, cam_z(3.0)), 0.2, 0.9),  # far off screen to the right
      ((0.0, -40.0, cam_z(3.0)), 0.2, 0.9),  # far off screen above
      ((0.3, 0.2, cam_z(4.0)), 30.0, 0.3),  # very large: covers everything
      ((-0.2, 0.1, cam_z(2.5)), 1e-5, 0.95),  # very small: a sub-pixel speck
      ((0.1, 0.1, cam_z(3.0)), 0.2, 1e-3),  # below 1/255 everywhere
      ((0.1, -0.1, cam_z(3.0)), 0.2, 0.999999),  # clamped to 0.99
      ((-0.3, -0.2, cam_z(3.5)), 0.25, 1.0),  # exactly opaque
      ((0.4 * width / f * 3.0, 0.0, cam_z(3.0)), 0.3, 0.7),  # straddles the right edge
  ]
  rng = np.random.default_rng(3)
  for mean, scale, opacity in extra:
    s["means"] = np.concatenate([s["means"], np.array(mean)[None] - t * [1, 1, 0]])
    s["scales"] = np.concatenate([s["scales"], np.full((1, 3), scale)])
    s["opacities"] = np.concatenate([s["opacities"], [opacity]])
    s["quats"] = np.concatenate([s["quats"], rng.normal(size=(1, 4))])
    s["colors"] = np.concatenate([s["colors"], rng.uniform(0, 1, (1, 3))])
  return s


@functools.lru_cache(maxsize=None)
def _jitted_rasterize(static_items):
  return jax.jit(functools.partial(rast.rasterize, **dict(static_items)))


def run_fast(s, width, height, dtype=np.float32, background=None, **kw):
  """Jitted rasterize (compiled once per static configuration); plans capacity if unset."""
  args = [np.asarray(s[k], dtype) for k in
          ("means", "quats", "scales", "opacities", "colors", "viewmat", "K")]
  if kw.get("tile_capacity") is None or kw.get("max_intersections") is None:
    cap = rast.plan_capacity(*args[:4], *args[5:], width=width, height=height,
                             tile_size=kw.get("tile_size", rast.DEFAULT_TILE_SIZE))
    kw.setdefault("tile_capacity", cap.tile_capacity)
    kw.setdefault("max_intersections", cap.max_intersections)
  static = tuple(sorted(dict(kw, width=width, height=height).items()))
  if background is not None:
    background = np.asarray(background, dtype)
  return _jitted_rasterize(static)(*args, background=background)


def run_reference(s, width, height, **kw):
  return ref.reference_rasterize(s["means"], s["quats"], s["scales"], s["opacities"],
                                 s["colors"], s["viewmat"], s["K"], width=width, height=height,
                                 **kw)


# A float32 alpha that lands exactly on the 1/255 skip threshold (or T on 1e-4) can
# round to the other side than in the float64 reference and flip one contribution
# on one pixel; gsplat against a float64 all-pairs renderer shows the same. These
# scenes have none today: at most this many isolated pixels may differ, every other
# pixel must be within the tolerance.
MAX_FLIPPED_PIXELS = 2


def _assert_close_but_flips(actual, expected, atol, rtol, name):
  bad = ~np.isclose(np.asarray(actual), expected, atol=atol, rtol=rtol)
  if bad.ndim == 3:
    bad = bad.any(-1)
  assert bad.sum() <= MAX_FLIPPED_PIXELS, (
      f"{name}: {bad.sum()} pixels off the reference by more than {atol}; worst "
      f"{np.max(np.abs(np.asarray(actual) - expected)):.3g}")


def assert_matches_reference(out, expected, tol=1e-5):
  _assert_close_but_flips(out.rgb, expected["rgb"], tol, 0, "rgb")
  _assert_close_but_flips(out.alpha, expected["alpha"], tol, 0, "alpha")
  # Depth is in metres (2..6 here): compare relatively.
  _assert_close_but_flips(out.depth, expected["depth"], tol, 2e-5, "depth")
  assert int(out.overflow) == 0


# Each parametrisation compiles its own shapes (~10 s on 2 cores): one stays in the
# fast suite, the rest are marked slow (still run by `make test`).
slow = pytest.mark.slow


@pytest.mark.parametrize("seed,n,width,height,sh_degree,tile_size", [
    (0, 80, 32, 32, None, 8),
    pytest.param(1, 150, 37, 29, None, 8, marks=slow),  # not a multiple of the tile size
    pytest.param(2, 200, 45, 23, 3, 16, marks=slow),
    pytest.param(3, 120, 50, 31, 1, 4, marks=slow),
    pytest.param(4, 60, 17, 40, 0, 8, marks=slow),
])
def test_matches_all_pairs_reference(seed, n, width, height, sh_degree, tile_size):
  s = random_scene(seed, n, width, height, sh_degree=sh_degree)
  kw = dict(sh_degree=sh_degree, background=BG)
  out = run_fast(s, width, height, tile_size=tile_size, **kw)
  assert out.rgb.shape == (height, width, 3)
  assert out.depth.shape == out.alpha.shape == (height, width)
  assert_matches_reference(out, run_reference(s, width, height, **kw))


@pytest.mark.parametrize("width,height", [(40, 30), pytest.param(33, 47, marks=slow)])
def test_edge_cases_match_reference(width, height):
  s = edge_case_scene(width, height)
  out = run_fast(s, width, height, background=BG)
  assert_matches_reference(out, run_reference(s, width, height, background=BG))


def test_float64_matches_reference_tightly():
  s = random_scene(5, 100, 24, 20, sh_degree=2)
  with jax.enable_x64(True):
    out = run_fast(s, 24, 20, dtype=np.float64, sh_degree=2)
    assert out.rgb.dtype == jnp.float64
    expected = run_reference(s, 24, 20, sh_degree=2)
    np.testing.assert_allclose(np.asarray(out.rgb), expected["rgb"], atol=1e-10)
    np.testing.assert_allclose(np.asarray(out.depth), expected["depth"], atol=1e-9)


def test_background_default_is_black_and_premultiplied():
  s = random_scene(0, 30, 20, 20)
  black = run_fast(s, 20, 20)
  white = run_fast(s, 20, 20, background=np.ones(3))
  np.testing.assert_allclose(np.asarray(white.rgb - black.rgb),
                             np.repeat(1.0 - np.asarray(black.alpha)[..., None], 3, -1),
                             atol=1e-6)


def test_empty_image_regions_have_zero_depth():
  s = random_scene(0, 1, 16, 16, scale_range=(0.01, 0.011))
  out = run_fast(s, 16, 16)
  assert float(out.alpha.min()) == 0.0
  assert np.all(np.asarray(out.depth)[np.asarray(out.alpha) == 0] == 0)


def test_tile_capacity_overflow_is_reported():
  s = random_scene(0, 300, 32, 32, scale_range=(0.2, 0.4))
  full = run_fast(s, 32, 32)
  needed = int(full.max_tile_load)
  assert int(full.overflow) == 0 and needed > 8
  small = run_fast(s, 32, 32, tile_capacity=8, max_intersections=int(full.num_intersections))
  assert int(small.overflow) > 0
  assert int(small.max_tile_load) == needed  # reports what the scene would need
  assert not np.allclose(np.asarray(small.rgb), np.asarray(full.rgb), atol=1e-5)


def test_intersection_overflow_is_reported():
  s = random_scene(1, 200, 32, 32)
  full = run_fast(s, 32, 32)
  total = int(full.num_intersections)
  small = run_fast(s, 32, 32, tile_capacity=256, max_intersections=total - 50)
  assert int(small.overflow) == 50
  assert int(small.num_intersections) == total


def test_plan_capacity_holds_the_scene():
  s = random_scene(2, 250, 40, 24)
  args = [np.asarray(s[k], np.float32) for k in
          ("means", "quats", "scales", "opacities", "viewmat", "K")]
  cap = rast.plan_capacity(*args, width=40, height=24)
  out = run_fast(s, 40, 24, tile_capacity=cap.tile_capacity,
                 max_intersections=cap.max_intersections)
  assert int(out.overflow) == 0
  assert cap.tile_capacity >= int(out.max_tile_load)
  assert cap.max_intersections >= int(out.num_intersections)


def test_jit_matches_eager():
  s = random_scene(3, 100, 30, 26, sh_degree=1)
  args = [np.asarray(s[k], np.float32) for k in
          ("means", "quats", "scales", "opacities", "colors", "viewmat", "K")]
  kw = dict(width=30, height=26, sh_degree=1, tile_capacity=128, max_intersections=4096)
  eager = rast.rasterize(*args, **kw)
  jitted = jax.jit(functools.partial(rast.rasterize, **kw))(*args)
  for a, b in zip(eager, jitted):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6, rtol=1e-5)


def test_unplanned_capacity_inside_jit_is_a_clear_error():
  s = random_scene(3, 10, 16, 16)
  args = [np.asarray(s[k], np.float32) for k in
          ("means", "quats", "scales", "opacities", "colors", "viewmat", "K")]
  with pytest.raises(ValueError, match="plan_capacity"):
    jax.jit(functools.partial(rast.rasterize, width=16, height=16))(*args)


def test_vmap_over_cameras():
  s = random_scene(4, 50, 20, 16)
  args = [np.asarray(s[k], np.float32) for k in
          ("means", "quats", "scales", "opacities", "colors")]
  kw = dict(width=20, height=16, tile_capacity=64, max_intersections=2048)
  views = np.stack([s["viewmat"], fd_jax.camera.yaw_matrix(5.0) @ s["viewmat"]]).astype(np.float32)
  K = np.asarray(s["K"], np.float32)
  batched = jax.jit(jax.vmap(lambda v: rast.rasterize(*args, v, K, **kw).rgb))(views)
  for i in range(2):
    np.testing.assert_allclose(np.asarray(batched[i]),
                               np.asarray(rast.rasterize(*args, views[i], K, **kw).rgb),
                               atol=1e-6)


def tiny_smooth_scene(sh_degree=None):
  """Few large Gaussians on a tiny image: every pixel far from every threshold."""
  rng = np.random.default_rng(11)
  n, width, height = 4, 10, 8
  means = np.stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-0.2, 0.2, n),
                    np.array([2.0, 2.6, 3.1, 3.7])], -1)
  quats = rng.normal(size=(n, 4))
  scales = rng.uniform(1.2, 1.8, (n, 3))
  opacities = rng.uniform(0.3, 0.6, n)
  colors = (rng.uniform(0.2, 0.8, (n, 3)) if sh_degree is None else
            0.3 * rng.normal(size=(n, (sh_degree + 1) ** 2, 3)))
  viewmat = np.array(fd_jax.camera.yaw_matrix(3.0), np.float64)
  viewmat[:3, 3] = (0.05, -0.02, 0.1)
  K = np.array([[12.0, 0, 5.2], [0, 12.0, 3.9], [0, 0, 1]])
  return [means, quats, scales, opacities, colors], viewmat, K, width, height


@pytest.mark.parametrize("sh_degree", [pytest.param(None, marks=slow), 1,
                                       pytest.param(3, marks=slow)])
def test_gradients_match_finite_differences(sh_degree):
  params, viewmat, K, width, height = tiny_smooth_scene(sh_degree)
  rng = np.random.default_rng(0)
  w_rgb, w_depth, w_alpha = (rng.normal(size=(height, width, 3)), rng.normal(size=(height, width)),
                             rng.normal(size=(height, width)))
  with jax.enable_x64(True):
    kw = dict(width=width, height=height, sh_degree=sh_degree, background=BG, tile_size=4,
              tile_capacity=8, max_intersections=256)

    def loss(means, quats, scales, opacities, colors):
      out = rast.rasterize(means, quats, scales, opacities, colors, viewmat, K, **kw)
      return (jnp.sum(out.rgb * w_rgb) + jnp.sum(out.depth * w_depth)
              + jnp.sum(out.alpha * w_alpha))

    args = [jnp.asarray(p, jnp.float64) for p in params]
    out = rast.rasterize(*args, viewmat, K, **kw)
    assert float(out.alpha.min()) > 0.3 and int(out.overflow) == 0
    jtu.check_grads(jax.jit(loss), args, order=1, modes=["rev"], atol=1e-5, rtol=1e-5, eps=1e-6)


def test_gradient_of_viewmat_direction_is_consistent():
  """d loss / d camera translation matches -d loss / d (all means) for identity rotation."""
  params, _, K, width, height = tiny_smooth_scene()
  with jax.enable_x64(True):
    kw = dict(width=width, height=height, tile_size=4, tile_capacity=8, max_intersections=256)
    args = [jnp.asarray(p, jnp.float64) for p in params]

    def loss(offset, means):
      view = jnp.eye(4, dtype=jnp.float64).at[:3, 3].set(offset)
      return jnp.sum(rast.rasterize(means, *args[1:], view, K, **kw).rgb ** 2)

    g_off, g_means = jax.jit(jax.grad(loss, argnums=(0, 1)))(jnp.zeros(3, jnp.float64), args[0])
    np.testing.assert_allclose(np.asarray(g_off), np.asarray(g_means.sum(0)), rtol=1e-8,
                               atol=1e-10)


def test_gradients_are_finite_at_degenerate_inputs():
  s = edge_case_scene(24, 20)
  s["quats"][3] = 0.0  # zero quaternion
  s["means"][5] = -s["viewmat"][:3, 3]  # exactly at the camera centre
  s["opacities"][6] = 0.0
  s["scales"][7] = 1e-8
  args = [jnp.asarray(s[k], jnp.float32) for k in
          ("means", "quats", "scales", "opacities", "colors")]
  kw = dict(width=24, height=20, background=BG, tile_capacity=128, max_intersections=4096)
  view, K = jnp.asarray(s["viewmat"], jnp.float32), jnp.asarray(s["K"], jnp.float32)

  def loss(*p):
    out = rast.rasterize(*p, view, K, **kw)
    return jnp.sum(out.rgb) + jnp.sum(out.depth) + jnp.sum(out.alpha)

  grads = jax.jit(jax.grad(loss, argnums=tuple(range(5))))(*args)
  for g in grads:
    assert np.all(np.isfinite(np.asarray(g)))
  # An exactly centred pixel: q = 0 at the Gaussian centre.
  means = jnp.array([[0.0, 0.0, 3.0]])
  one = dict(quats=jnp.array([[1.0, 0, 0, 0]]), scales=jnp.full((1, 3), 0.1),
             opacities=jnp.array([0.5]), colors=jnp.ones((1, 3)))
  K1 = jnp.array([[10.0, 0, 4.5], [0, 10.0, 4.5], [0, 0, 1]])
  g = jax.grad(lambda m: rast.rasterize(m, one["quats"], one["scales"], one["opacities"],
                                        one["colors"], jnp.eye(4), K1, width=9, height=9,
                                        tile_capacity=32, max_intersections=256).rgb.sum())(means)
  assert np.all(np.isfinite(np.asarray(g)))


def test_render_scene_ignores_invalid_slots_and_does_not_retrace():
  s = random_scene(6, 40, 24, 16)
  scene = gs.make_scene(means=s["means"], quats=s["quats"], scales=s["scales"],
                        opacities=s["opacities"], colors=s["colors"])
  cam = fd_jax.camera.make_camera(fx=s["K"][0, 0], fy=s["K"][1, 1], cx=s["K"][0, 2],
                                  cy=s["K"][1, 2], width=24, height=16, viewmat=s["viewmat"])
  traces = []

  def render_rgb(scene, cam):
    traces.append(1)
    return fd_jax.render(scene, cam, tile_capacity=128, max_intersections=4096).rgb

  render_jit = jax.jit(render_rgb)
  half = gs.compact(dataclass_replace_valid(scene, np.arange(40) < 20), capacity=40)
  first = render_jit(half, cam)
  expected_half = run_fast({k: (v[:20] if np.ndim(v) and len(v) == 40 else v)
                            for k, v in s.items()}, 24, 16)
  np.testing.assert_allclose(np.asarray(first), np.asarray(expected_half.rgb), atol=1e-6)
  rest = gs.compact(dataclass_replace_valid(scene, np.arange(40) >= 20))
  grown = gs.append_into_capacity(half, rest)
  full = render_jit(grown, cam)
  np.testing.assert_allclose(np.asarray(full), np.asarray(run_fast(s, 24, 16).rgb), atol=1e-6)
  assert len(traces) == 1


def dataclass_replace_valid(scene, valid):
  return dataclass_replace(scene, valid=jnp.asarray(valid))


def dataclass_replace(scene, **fields):
  import dataclasses  # pylint: disable=import-outside-toplevel
  return dataclasses.replace(scene, **fields)


def test_bad_shapes_are_clear_errors():
  s = random_scene(0, 5, 8, 8)
  args = [np.asarray(s[k], np.float32) for k in
          ("means", "quats", "scales", "opacities", "colors", "viewmat", "K")]
  args[2] = args[2][:, :2]
  with pytest.raises(ValueError, match="scales"):
    rast.rasterize(*args, width=8, height=8)


@pytest.mark.slow  # eager: every primitive of the rasterizer runs (and compiles) on its own
def test_eager_autodiff_plans_capacity_and_matches_finite_differences():
  """grad / value_and_grad / vjp of an eager function without capacities plan them
  from the primal values; the gradients match finite differences (float64)."""
  params, viewmat, K, width, height = tiny_smooth_scene(sh_degree=1)
  rng = np.random.default_rng(1)
  w_rgb, w_depth = rng.normal(size=(height, width, 3)), rng.normal(size=(height, width))
  with jax.enable_x64(True):
    kw = dict(width=width, height=height, sh_degree=1, background=BG, tile_size=4)

    def loss(means, quats, scales, opacities, colors):
      out = rast.rasterize(means, quats, scales, opacities, colors, viewmat, K, **kw)
      return jnp.sum(out.rgb * w_rgb) + jnp.sum(out.depth * w_depth) + jnp.sum(out.alpha)

    args = [jnp.asarray(p, jnp.float64) for p in params]
    # check_grads differentiates `loss` eagerly with jax.vjp.
    jtu.check_grads(loss, args, order=1, modes=["rev"], atol=1e-5, rtol=1e-5, eps=1e-6)
    grads = jax.grad(loss, argnums=(0, 2, 4))(*args)
    value, grads_vg = jax.value_and_grad(loss, argnums=(0, 2, 4))(*args)
    _, pullback = jax.vjp(loss, *args)
    grads_vjp = pullback(jnp.ones((), jnp.float64))
    np.testing.assert_allclose(float(value), float(loss(*args)), rtol=1e-12)
    for a, b, c in zip(grads, grads_vg, (grads_vjp[0], grads_vjp[2], grads_vjp[4])):
      np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12)
      np.testing.assert_allclose(np.asarray(a), np.asarray(c), rtol=1e-12)
    # render() takes the same path.
    scene = gs.make_scene(means=params[0], quats=params[1], scales=params[2],
                          opacities=params[3], colors=params[4][:, 0] * gs.SH_C0 + 0.5)
    cam = fd_jax.camera.make_camera(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2],
                                    width=width, height=height, viewmat=viewmat)
    g_means = jax.grad(lambda m: jnp.sum(fd_jax.render(
        dataclass_replace(scene, means=m), cam, tile_size=4).rgb))(scene.means)
    assert np.all(np.isfinite(np.asarray(g_means))) and float(jnp.max(jnp.abs(g_means))) > 0


def test_autodiff_under_jit_without_capacities_is_a_clear_error():
  params, viewmat, K, width, height = tiny_smooth_scene()
  args = [jnp.asarray(p, jnp.float32) for p in params]
  loss = lambda m: jnp.sum(rast.rasterize(m, *args[1:], viewmat, K, width=width,
                                          height=height).rgb)
  with pytest.raises(ValueError, match="plan_capacity"):
    jax.jit(jax.grad(loss))(args[0])


def test_float32_gradients_match_float64():
  """The backward's per-tile pixel sums are moment expansions about the tile centre;
  in float32 they must stay as accurate as direct sums, also for Gaussians whose
  centre is far from the tiles they cover."""
  s = edge_case_scene(24, 20)
  kw = dict(width=24, height=20, background=BG, tile_capacity=128, max_intersections=4096)

  def grads(dtype):
    args = [jnp.asarray(s[k], dtype) for k in
            ("means", "quats", "scales", "opacities", "colors")]
    view, K = jnp.asarray(s["viewmat"], dtype), jnp.asarray(s["K"], dtype)

    def loss(*p):
      out = rast.rasterize(*p, view, K, **kw)
      return jnp.sum(out.rgb) + jnp.sum(out.alpha) + 0.1 * jnp.sum(out.depth)

    return jax.jit(jax.grad(loss, argnums=tuple(range(5))))(*args)

  g32 = grads(jnp.float32)
  with jax.enable_x64(True):
    g64 = grads(jnp.float64)
  for a, b in zip(g32, g64):
    b = np.asarray(b)
    np.testing.assert_allclose(np.asarray(a), b, atol=2e-3 * np.max(np.abs(b)), rtol=1e-2)


def test_plan_capacity_matches_the_rasterizer_counts():
  s = random_scene(9, 300, 48, 40, scale_range=(0.05, 0.4))
  args = [np.asarray(s[k], np.float32) for k in
          ("means", "quats", "scales", "opacities", "viewmat", "K")]
  cap = rast.plan_capacity(*args, width=48, height=40, margin=1.0)
  out = run_fast(s, 48, 40, tile_capacity=cap.tile_capacity,
                 max_intersections=cap.max_intersections)
  assert cap.max_intersections == binning.round_up(int(out.num_intersections) + 1, 4096)
  assert cap.tile_capacity == binning.round_up(int(out.max_tile_load) + 1, 32)


def _touching(s, width, height, K=None):
  """Gaussians of `s` that touch a width x height image through K (default s["K"])."""
  args = [jnp.asarray(s[k], jnp.float32) for k in ("means", "quats", "scales", "opacities",
                                                    "viewmat")]
  p = rast.project(*args, jnp.asarray(s["K"] if K is None else K, jnp.float32), width=width,
                   height=height)
  return int(jnp.sum(binning.tile_ranges(p, width, height, 8)[2] > 0))


def test_max_visible_gives_the_same_image_and_gradients():
  # Spread wide so that most Gaussians miss the image: the compacted path sorts only
  # the rest, and must give the same lists, hence the same image and gradients.
  s = random_scene(11, 400, 32, 24)
  s["means"][:, :2] *= 3.0
  vis = _touching(s, 32, 24)
  assert 20 < vis < 200
  kw = dict(tile_capacity=256, max_intersections=8192)
  full = run_fast(s, 32, 24, **kw)
  cut = run_fast(s, 32, 24, max_visible=vis, **kw)
  for name in ("rgb", "alpha", "depth", "num_intersections", "max_tile_load", "overflow"):
    np.testing.assert_array_equal(np.asarray(getattr(cut, name)),
                                  np.asarray(getattr(full, name)), err_msg=name)
  args = [jnp.asarray(s[k], jnp.float32) for k in
          ("means", "quats", "scales", "opacities", "colors", "viewmat", "K")]

  def loss(max_visible, *a):
    return jnp.sum(rast.rasterize(*a, width=32, height=24, max_visible=max_visible,
                                  **kw).rgb * jnp.linspace(0.5, 1.5, 3))
  g_full = jax.jit(jax.grad(functools.partial(loss, None), argnums=(0, 1, 2, 3, 4)))(*args)
  g_cut = jax.jit(jax.grad(functools.partial(loss, vis), argnums=(0, 1, 2, 3, 4)))(*args)
  for a, b in zip(g_cut, g_full):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
  # Too small a max_visible drops the last Gaussians' intersections, counted.
  short = run_fast(s, 32, 24, max_visible=vis - 10, **kw)
  assert int(short.overflow) > 0
  assert int(short.num_intersections) == int(full.num_intersections)


def test_plan_capacity_counts_visible_gaussians():
  s = random_scene(12, 300, 40, 24)
  s["means"][:, :2] *= 2.0
  args = [np.asarray(s[k], np.float32) for k in
          ("means", "quats", "scales", "opacities", "viewmat", "K")]
  cap = rast.plan_capacity(*args, width=40, height=24)
  assert cap.max_visible == binning.round_up(_touching(s, 40, 24) + 1, 4096)
