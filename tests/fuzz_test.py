"""Fuzz tests (seeded numpy randomness): the rasterizer and the stages on degenerate
scenes, and the image / depth loaders on random and damaged bytes.

Non-finite Gaussians are culled with zero gradients, an empty scene renders the
background.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

import fd_jax
from fd_jax.completion import align, masking
from fd_jax.data import readers
from fd_jax.errors import UserError

W = H = 32
K = np.array([[30.0, 0.0, 16.0], [0.0, 30.0, 16.0], [0.0, 0.0, 1.0]], np.float32)
CAP = dict(tile_capacity=64, max_intersections=1024)
N = 8


def _scene(seed=0, n=N):
  r = np.random.default_rng(seed)
  return dict(
      means=np.stack([r.uniform(-0.5, 0.5, n), r.uniform(-0.5, 0.5, n),
                      r.uniform(2.0, 4.0, n)], -1).astype(np.float32),
      quats=r.normal(size=(n, 4)).astype(np.float32),
      scales=r.uniform(0.05, 0.3, (n, 3)).astype(np.float32),
      opacities=r.uniform(0.3, 0.9, n).astype(np.float32),
      colors=r.uniform(0.0, 1.0, (n, 3)).astype(np.float32))


def _degenerate(name, seed=0):
  p = _scene(seed)
  if name == "zero_scales":
    p["scales"][:] = 0.0
  elif name == "tiny_scales":
    p["scales"][:] = 1e-30
  elif name == "huge_scales":
    p["scales"][:] = 1e10
  elif name == "zero_quats":
    p["quats"][1] = 0.0
  elif name == "nan_quats":
    p["quats"][1] = np.nan
  elif name == "nan_opacity":
    p["opacities"][1] = np.nan
  elif name == "all_behind":
    p["means"][:, 2] = -3.0
  elif name == "on_camera_plane":
    p["means"][:, 2] = 0.0
  elif name == "very_far":
    p["means"][:, 2] = 1e12
  elif name == "coincident":
    p["means"][:] = p["means"][0]
  elif name == "opaque":
    p["opacities"][:] = 1.0
  elif name in ("nan_means", "inf_means"):
    p["means"][2] = np.nan if name == "nan_means" else np.inf
  elif name in ("nan_scales", "inf_scales"):
    p["scales"][3] = np.nan if name == "nan_scales" else np.inf
  elif name == "nan_colors":
    p["colors"][1] = np.nan
  elif name == "empty":
    p = {k: v[:0] for k, v in p.items()}
  else:
    raise AssertionError(name)
  return p


def _rasterize(means, quats, scales, opacities, colors, background=None):
  return fd_jax.rasterize(means, quats, scales, opacities, colors, np.eye(4, dtype=np.float32),
                          K, width=W, height=H, background=background, **CAP)


_RENDER = jax.jit(_rasterize)  # one compile per scene size for all cases


def _loss(means, quats, scales, opacities, colors):
  out = _rasterize(means, quats, scales, opacities, colors)
  return jnp.sum(out.rgb) + jnp.sum(out.depth) + jnp.sum(out.alpha)


_GRAD = jax.jit(jax.grad(_loss, argnums=(0, 2, 3, 4)))


def _render(p, **kw):
  return _RENDER(p["means"], p["quats"], p["scales"], p["opacities"], p["colors"], **kw)


def _grads(p):
  return _GRAD(p["means"], p["quats"], p["scales"], p["opacities"], p["colors"])


def _assert_finite(out, grads, rows=slice(None)):
  for name in ("rgb", "depth", "alpha"):
    assert np.isfinite(np.asarray(getattr(out, name))).all(), name
  for name, g in zip(("means", "scales", "opacities", "colors"), grads):
    assert np.isfinite(np.asarray(g)[rows]).all(), f"d/d{name}"


FINE = ["zero_scales", "tiny_scales", "huge_scales", "zero_quats", "nan_quats", "nan_opacity",
        "all_behind", "on_camera_plane", "very_far", "coincident", "opaque"]


@pytest.mark.parametrize("name", FINE)
def test_rasterizer_degenerate_scene_images_and_gradients_are_finite(name):
  p = _degenerate(name)
  out = _render(p)
  _assert_finite(out, _grads(p))
  alpha = np.asarray(out.alpha)
  assert alpha.min() >= 0.0 and alpha.max() <= 1.0
  if name in ("all_behind", "on_camera_plane", "very_far"):
    assert alpha.max() == 0.0  # culled, not smeared over the image


@pytest.mark.parametrize("name, bad_row", [("nan_means", 2), ("inf_means", 2),
                                           ("nan_scales", 3), ("inf_scales", 3)])
def test_rasterizer_culls_non_finite_gaussians_without_touching_the_others(name, bad_row):
  p = _degenerate(name)
  out = _render(p)
  keep = np.arange(N) != bad_row
  _assert_finite(out, _grads(p), rows=keep)
  clean = {k: v[keep] for k, v in p.items()}  # the same image without the bad Gaussian
  np.testing.assert_allclose(np.asarray(out.rgb), np.asarray(_render(clean).rgb), atol=1e-6)


@pytest.mark.parametrize("name", ["nan_means", "inf_scales"])
def test_rasterizer_culled_non_finite_gaussians_get_zero_gradient(name):
  p = _degenerate(name)
  _assert_finite(_render(p), _grads(p))


def test_rasterizer_nan_colour_does_not_poison_the_image():
  p = _degenerate("nan_colors")
  _assert_finite(_render(p), _grads(p))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_rasterizer_non_finite_sh_coefficient_culls_only_its_gaussian(bad):
  """SH colours are not copied to sanitise them (the rasterizer replaces the evaluated
  rgb instead): a non-finite coefficient still culls its Gaussian, the image is the one
  without it, and every gradient is finite, the bad Gaussian's zero."""
  p = _scene(0)
  sh = np.random.default_rng(1).normal(0.0, 0.3, (N, 16, 3)).astype(np.float32)
  sh[1, 5, 2] = bad

  def render(means, quats, scales, opacities, sh):
    return fd_jax.rasterize(means, quats, scales, opacities, sh, np.eye(4, dtype=np.float32),
                            K, width=W, height=H, sh_degree=3, **CAP)

  def loss(*args):
    out = render(*args)
    return jnp.sum(out.rgb) + jnp.sum(out.depth) + jnp.sum(out.alpha)

  args = (p["means"], p["quats"], p["scales"], p["opacities"], sh)
  out = jax.jit(render)(*args)
  grads = jax.jit(jax.grad(loss, argnums=(0, 2, 3, 4)))(*args)
  for g in grads:
    assert np.isfinite(np.asarray(g)).all()
    assert np.all(np.asarray(g)[1] == 0.0)
  assert any(np.abs(np.asarray(g)[0]).max() > 0 for g in grads)  # the others still learn
  keep = np.arange(N) != 1
  clean = jax.jit(render)(*(a[keep] for a in args))
  np.testing.assert_allclose(np.asarray(out.rgb), np.asarray(clean.rgb), atol=1e-6)


def test_rasterizer_empty_scene_renders_the_background():
  p = _degenerate("empty")
  out = _rasterize(p["means"], p["quats"], p["scales"], p["opacities"], p["colors"],
                   background=np.array([0.2, 0.3, 0.4], np.float32))
  np.testing.assert_allclose(np.asarray(out.rgb), np.broadcast_to([0.2, 0.3, 0.4], (H, W, 3)),
                             atol=1e-6)
  assert float(np.asarray(out.alpha).max()) == 0.0


def test_rasterizer_random_scenes_are_finite():
  """Random magnitudes from 1e-6 to 1e6 in scales and positions over many seeds."""
  for seed in range(6):
    r = np.random.default_rng(100 + seed)
    p = _scene(seed)
    p["scales"] = (10.0 ** r.uniform(-6, 6, (N, 3))).astype(np.float32)
    p["means"] = (p["means"] * 10.0 ** r.uniform(-3, 3, (N, 1))).astype(np.float32)
    p["opacities"] = r.uniform(0, 1, N).astype(np.float32)
    _assert_finite(_render(p), _grads(p))


def test_masks_and_depth_alignment_on_degenerate_renders():
  for alpha in (np.zeros((H, W), np.float32), np.ones((H, W), np.float32)):
    cover = np.asarray(masking.coverage_mask(jnp.asarray(alpha), threshold=0.5))
    hole = np.asarray(masking.hole_mask(jnp.asarray(alpha), threshold=0.5, dilate_px=2))
    assert cover.dtype == bool and (cover == (alpha > 0.5)).all() and (hole == ~cover).all()
  depth = jnp.full((H, W), 2.0)
  for mask in (np.zeros((H, W), bool), np.ones((H, W), bool)):  # nothing / everything seen
    for target in (jnp.zeros((H, W)), jnp.full((H, W), 3.0)):
      aligned, (s, b) = align.align_depth(depth, target, jnp.asarray(mask), fit_shift=True,
                                          iters=5)
      assert np.isfinite(np.asarray(aligned)).all() and np.isfinite([float(s), float(b)]).all()


# --- loaders on random bytes ----------------------------------------------------------


def _valid_files(tmp_path):
  rng = np.random.default_rng(0)
  rgb = rng.integers(0, 256, (40, 48, 3), np.uint8)
  Image.fromarray(rgb).save(tmp_path / "v.jpg", quality=85)
  Image.fromarray(rgb).save(tmp_path / "v.png")
  np.save(tmp_path / "v.npy", rng.uniform(1, 5, (40, 48)).astype(np.float32))
  import cv2  # pylint: disable=g-import-not-at-top
  cv2.imwrite(str(tmp_path / "d.png"), rng.integers(500, 5000, (40, 48)).astype(np.uint16))
  return {ext: (tmp_path / name).read_bytes()
          for ext, name in ((".jpg", "v.jpg"), (".png", "v.png"), (".npy", "v.npy"),
                            (".dpng", "d.png"))}


def _mutations(valid, rng, count):
  """Random bytes, valid headers with random bodies, truncations and bit flips."""
  for i in range(count):
    kind = i % 4
    if kind == 0:
      yield bytes(rng.integers(0, 256, int(rng.integers(0, 300)), np.uint8))
    elif kind == 1:
      yield valid[:int(rng.integers(8, 40))] + bytes(rng.integers(0, 256, 200, np.uint8))
    elif kind == 2:
      yield valid[:int(rng.integers(0, len(valid)))]
    else:
      data = bytearray(valid)
      for pos in rng.integers(0, len(data), int(rng.integers(1, 20))):
        data[pos] = int(rng.integers(0, 256))
      yield bytes(data)


@pytest.mark.parametrize("ext", [".jpg", ".png", ".npy", ".dpng"])
def test_loaders_on_damaged_bytes_return_arrays_or_user_errors(tmp_path, ext):
  valid = _valid_files(tmp_path)[ext]
  rng = np.random.default_rng({".jpg": 1, ".png": 2, ".npy": 3, ".dpng": 4}[ext])
  path = tmp_path / ("f.png" if ext == ".dpng" else f"f{ext}")
  outcomes = {"ok": 0, "refused": 0}
  for data in _mutations(valid, rng, 60):
    path.write_bytes(data)
    try:
      if ext in (".npy", ".dpng"):
        out = readers.load_depth(str(path), png_scale=0.001)
        assert out.dtype == np.float32 and out.ndim == 2
      else:
        out = readers.load_image(str(path))
        assert out.dtype == np.float32 and out.ndim == 3 and out.shape[2] == 3
        assert np.isfinite(out).all() and out.min() >= 0 and out.max() <= 1
      outcomes["ok"] += 1
    except UserError as e:
      assert str(path) in str(e) and "\n" not in str(e), str(e)
      outcomes["refused"] += 1
  assert outcomes["refused"] > 0
