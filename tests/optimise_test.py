"""Tests for fd_jax.completion.optimise: the jitted Adam step over every Gaussian against all frames."""

import dataclasses
import itertools
import types
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import reference_rasterizer as ref

from fd_jax.completion import losses
from fd_jax.completion import optimise
from fd_jax.errors import UserError
from fd_jax.splatting import camera, native, rasterizer
from fd_jax.splatting import gaussians as gs

W, H = 32, 24
N_VALID, N_INVALID = 96, 16
BACKGROUND = (0.1, 0.2, 0.3)
# Distinct learning rates per leaf (quats frozen), so a mix-up between leaves shows.
LRS = (("means", 1e-3), ("quats", 0.0), ("log_scales", 1e-2), ("opacity_logits", 2e-2),
       ("sh", 5e-2))

def _copy(tree):
  """A fresh copy: the step donates its scene and optimiser state."""
  return jax.tree_util.tree_map(jnp.array, tree)


def _scene(seed=0):
  """N_VALID Gaussians in front of the camera, then N_INVALID bright invalid slots."""
  rng = np.random.default_rng(seed)
  n = N_VALID + N_INVALID
  z = rng.uniform(2.0, 4.0, n)
  means = np.stack([rng.uniform(-0.6, 0.6, n) * z, rng.uniform(-0.45, 0.45, n) * z, z], -1)
  scales = rng.uniform(0.05, 0.2, (n, 3))
  scales[N_VALID:] = 0.5  # Large and opaque: they would cover the image if rendered.
  opacities = rng.uniform(0.4, 0.9, n)
  opacities[N_VALID:] = 0.95
  colors = rng.uniform(size=(n, 3))
  colors[N_VALID:] = 1.0
  valid = np.arange(n) < N_VALID
  return gs.make_scene(means=means, quats=rng.normal(size=(n, 4)), scales=scales,
                       opacities=opacities, colors=colors, valid=valid)


def _perturbed(scene, seed=1):
  rng = np.random.default_rng(seed)
  n = scene.capacity
  return dataclasses.replace(
      scene, means=scene.means + jnp.asarray(rng.normal(0, 0.03, (n, 3)), jnp.float32),
      sh=scene.sh + jnp.asarray(rng.normal(0, 0.6, scene.sh.shape), jnp.float32))


def _reference_rgb(scene, cam):
  """Float64 brute-force render of the VALID Gaussians only."""
  keep = np.asarray(scene.valid)
  means, quats, scales, opacities, sh = (np.asarray(a, np.float64)[keep]
                                         for a in gs.activated(scene))
  return ref.reference_rasterize(means, quats, scales, opacities, sh, np.asarray(cam.viewmat),
                                 np.asarray(cam.K), width=W, height=H, sh_degree=0,
                                 background=BACKGROUND, eps2d=0.3)["rgb"]


def _reference_l1(scene, cam, target):
  return float(np.mean(np.abs(_reference_rgb(scene, cam) - np.asarray(target, np.float64))))


@pytest.fixture(scope="module")
def problem():
  """Scene, cameras, targets and capacities shared by every test (no compilation here)."""
  scene = _scene()
  cams = [camera.make_camera(fx=30.0, fy=30.0, cx=16.0, cy=12.0, width=W, height=H)]
  cams += [camera.rotate_yaw(cams[0], 8.0), camera.rotate_yaw(cams[0], -6.0)]
  truth = _perturbed(scene)
  targets = [_reference_rgb(truth, c).astype(np.float32) for c in cams]
  caps = []
  for s in (scene, truth):
    means, quats, scales, opacities, _ = gs.activated(s)
    caps += [rasterizer.plan_capacity(means, quats, scales, opacities, c.viewmat, c.K,
                                      width=W, height=H, tile_size=8, eps2d=0.3, margin=2.0)
             for c in cams]
  rng = np.random.default_rng(5)
  noise = [rng.uniform(size=(H, W, 3)).astype(np.float32) for _ in range(2)]
  return types.SimpleNamespace(
      scene=scene, cams=cams, targets=targets, noise=noise,
      tile_capacity=max(c.tile_capacity for c in caps),
      max_intersections=max(c.max_intersections for c in caps))


@pytest.fixture(scope="module")
def trace_count():
  """Counts how often the step's renderer is traced (a Python side effect under jit)."""
  count = [0]
  real = rasterizer.rasterize

  def counting_rasterize(*args, **kwargs):
    count[0] += 1
    return real(*args, **kwargs)

  with pytest.MonkeyPatch.context() as mp:
    mp.setattr(optimise, "rasterizer",
               types.SimpleNamespace(**{**vars(rasterizer), "rasterize": counting_rasterize}))
    yield count


def _settings(problem, frames_per_iter):
  return optimise.OptimiseSettings(
      lrs=LRS, width=W, height=H, tile_size=8, eps2d=0.3, tile_capacity=problem.tile_capacity,
      max_intersections=problem.max_intersections, frames_per_iter=frames_per_iter,
      background=BACKGROUND, loss="l1", optimizer="adam", ssim_weight=0.2)


@pytest.fixture(scope="module")
def full_step(problem, trace_count):
  """(optimiser, step) rendering all F = 3 frame slots every step."""
  del trace_count
  return optimise.make_optimise_step(_settings(problem, 0), problem.cams[0].K)


@pytest.fixture(scope="module")
def sampled_step(problem, trace_count):
  """(optimiser, step) drawing 2 of the F = 4 frame slots per step."""
  del trace_count
  return optimise.make_optimise_step(_settings(problem, 2), problem.cams[0].K)


def _frames(problem, targets, cam_ids, weights):
  return optimise.Frames(jnp.asarray(np.stack(targets), jnp.float32),
                         jnp.stack([problem.cams[i].viewmat for i in cam_ids]),
                         jnp.asarray(weights, jnp.float32))


def _run(step_pair, scene, frames, key=0, opt_state=None):
  optimiser, step = step_pair
  if opt_state is None:
    opt_state = optimiser.init(optimise.trainable(scene))
  new_scene, new_state, aux = step(_copy(scene), _copy(opt_state), frames, jax.random.key(key))
  return new_scene, new_state, jax.tree_util.tree_map(np.asarray, aux)


def _iterate(step_pair, scene, frames, iters):
  """`iters` steps from a fresh optimiser state; returns (scene, [aux per step])."""
  optimiser, step = step_pair
  scene = _copy(scene)
  opt_state = optimiser.init(optimise.trainable(scene))
  auxes = []
  for i in range(iters):
    scene, opt_state, aux = step(scene, opt_state, frames, jax.random.key(i))
    auxes.append(jax.tree_util.tree_map(np.asarray, aux))
  return scene, auxes


def _assert_same_step(a, b):
  for leaf_a, leaf_b in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
    np.testing.assert_array_equal(np.asarray(leaf_a), np.asarray(leaf_b))


def test_trainable_leaves_exclude_valid():
  scene = _scene()
  params = optimise.trainable(scene)
  assert set(params) == {"means", "quats", "log_scales", "opacity_logits", "sh"}
  assert params["sh"] is scene.sh


def test_first_loss_is_the_weighted_l1_of_the_reference_render(problem, full_step):
  """aux['loss'] (before the update) = sum w_f L1_f / sum w_f, invalid slots unrendered."""
  t = problem.targets
  frames = _frames(problem, [t[0], t[1], problem.noise[0]], [0, 1, 2], [1.0, 3.0, 0.0])
  _, _, aux = _run(full_step, problem.scene, frames)
  l1 = [_reference_l1(problem.scene, problem.cams[i], t[i]) for i in (0, 1)]
  assert l1[0] != pytest.approx(l1[1], abs=1e-3)  # The weighting is visible.
  assert float(aux["loss"]) == pytest.approx((l1[0] + 3.0 * l1[1]) / 4.0, abs=2e-5)
  assert int(aux["overflow"]) == 0


def test_optimise_lowers_the_l1_loss(problem, full_step):
  t = problem.targets
  frames = _frames(problem, [t[0], t[1], problem.noise[0]], [0, 1, 2], [1.0, 1.0, 0.0])
  scene, auxes = _iterate(full_step, problem.scene, frames, 40)
  losses = [float(aux["loss"]) for aux in auxes]
  assert all(int(aux["overflow"]) == 0 for aux in auxes)
  assert losses[-1] < 0.6 * losses[0]
  before = np.mean([_reference_l1(problem.scene, problem.cams[i], t[i]) for i in (0, 1)])
  after = np.mean([_reference_l1(scene, problem.cams[i], t[i]) for i in (0, 1)])
  assert after < 0.6 * before


def test_step_does_not_retrace(problem, full_step, trace_count):
  """New weights, targets, keys and frames being added reuse the one compiled step."""
  optimiser, step = full_step
  t = problem.targets
  scene = _copy(problem.scene)
  opt_state = optimiser.init(optimise.trainable(scene))
  frames = _frames(problem, [t[0], t[0], t[0]], [0, 0, 0], [1.0, 0.0, 0.0])
  scene, opt_state, _ = step(scene, opt_state, frames, jax.random.key(0))
  traced = trace_count[0]
  assert traced >= 1  # The counter sees tracing at all.
  for i, (targets, cams, weights) in enumerate([
      ([t[0], t[1], t[0]], [0, 1, 0], [1.0, 1.0, 0.0]),
      ([t[0], t[1], t[2]], [0, 1, 2], [1.0, 1.0, 1.0]),
      ([t[0], t[1], t[2]], [0, 1, 2], [2.0, 0.5, 1.0]),
  ]):
    scene, opt_state, aux = step(scene, opt_state, _frames(problem, targets, cams, weights),
                                 jax.random.key(i + 1))
  jax.block_until_ready(aux)
  assert trace_count[0] == traced
  if hasattr(step, "_cache_size"):
    assert step._cache_size() == 1  # pylint: disable=protected-access


def test_the_step_donates_every_scene_and_optimiser_state_buffer(problem, full_step):
  """The jitted step reuses its input buffers (donate_argnums=(0, 1)): no buffer is
  refused ("Some donated buffers were not usable"), and every donated input is consumed."""
  optimiser, step = full_step
  scene = _copy(problem.scene)
  opt_state = optimiser.init(optimise.trainable(scene))
  frames = _frames(problem, problem.targets, [0, 1, 2], [1.0, 1.0, 1.0])
  with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    out = step(scene, opt_state, frames, jax.random.key(0))
    jax.block_until_ready(out)
  assert not [w for w in caught if "donated" in str(w.message)], [str(w.message) for w in caught]
  donated = jax.tree_util.tree_leaves((scene, opt_state))
  assert donated and all(leaf.is_deleted() for leaf in donated)
  kept = [leaf for leaf in jax.tree_util.tree_leaves(frames) if isinstance(leaf, jax.Array)]
  assert kept and not any(leaf.is_deleted() for leaf in kept)  # frames are not donated


def test_zero_weight_frames_do_not_influence_the_full_step(problem, full_step):
  t = problem.targets
  weights = [1.0, 1.0, 0.0]
  a = _run(full_step, problem.scene, _frames(problem, [t[0], t[1], problem.noise[0]],
                                             [0, 1, 2], weights))
  b = _run(full_step, problem.scene, _frames(problem, [t[0], t[1], problem.noise[1]],
                                             [0, 1, 0], weights))
  _assert_same_step(a, b)
  # ...whereas the same slot with a positive weight does change the step.
  c = _run(full_step, problem.scene, _frames(problem, [t[0], t[1], problem.noise[1]],
                                             [0, 1, 0], [1.0, 1.0, 0.5]))
  assert float(c[2]["loss"]) != pytest.approx(float(a[2]["loss"]), abs=1e-4)


def test_sampling_draws_only_positive_weight_frames(problem, sampled_step):
  """With 3 positive slots of 4, each step's loss is the mean L1 of 2 positive frames."""
  t = problem.targets
  white = np.ones((H, W, 3), np.float32)  # Far from every render: drawing it would show.
  frames = _frames(problem, [t[0], t[1], t[2], white], [0, 1, 2, 0], [1.0, 1.0, 1.0, 0.0])
  l1 = [_reference_l1(problem.scene, problem.cams[i], t[i]) for i in range(3)]
  l1.append(_reference_l1(problem.scene, problem.cams[0], white))
  pairs = {pair: (l1[pair[0]] + l1[pair[1]]) / 2 for pair in itertools.combinations(range(4), 2)}
  seen = set()
  for key in range(8):
    _, _, aux = _run(sampled_step, problem.scene, frames, key=key)
    loss = float(aux["loss"])
    drawn = min(pairs, key=lambda p: abs(pairs[p] - loss))
    assert pairs[drawn] == pytest.approx(loss, abs=2e-5)
    assert 3 not in drawn, f"key {key} drew the zero-weight slot: {drawn}"
    seen.add(drawn)
  assert len(seen) >= 2  # Frames are actually drawn at random.


def test_zero_weight_slot_does_not_influence_the_sampled_step(problem, sampled_step):
  t = problem.targets
  weights = [1.0, 0.0, 1.0, 1.0]
  for key in range(4):
    a = _run(sampled_step, problem.scene, _frames(problem, [t[0], problem.noise[0], t[2], t[1]],
                                                  [0, 1, 2, 1], weights), key=key)
    b = _run(sampled_step, problem.scene, _frames(problem, [t[0], problem.noise[1], t[2], t[1]],
                                                  [0, 2, 2, 1], weights), key=key)
    _assert_same_step(a, b)


def test_sampling_never_draws_zero_weight_slots_when_few_frames_are_positive(
    problem, sampled_step):
  """One positive slot, frames_per_iter = 2: only that frame may enter the loss."""
  t = problem.targets
  frames = _frames(problem, [t[0], problem.noise[0], problem.noise[1], problem.noise[0]],
                   [0, 1, 2, 0], [1.0, 0.0, 0.0, 0.0])
  want = _reference_l1(problem.scene, problem.cams[0], t[0])
  for key in range(3):
    _, _, aux = _run(sampled_step, problem.scene, frames, key=key)
    assert float(aux["loss"]) == pytest.approx(want, abs=2e-5)


def test_invalid_gaussians_stay_unchanged_and_do_not_affect_the_step(problem, full_step):
  t = problem.targets
  frames = _frames(problem, [t[0], t[1], problem.noise[0]], [0, 1, 2], [1.0, 1.0, 0.0])
  scene, _ = _iterate(full_step, problem.scene, frames, 3)
  for name in optimise.TRAINABLE + ("valid",):
    np.testing.assert_array_equal(np.asarray(getattr(scene, name))[N_VALID:],
                                  np.asarray(getattr(problem.scene, name))[N_VALID:],
                                  err_msg=name)
  assert not np.array_equal(np.asarray(scene.sh)[:N_VALID], np.asarray(problem.scene.sh)[:N_VALID])
  # Other values in the invalid slots change nothing for the valid ones.
  rng = np.random.default_rng(9)
  other = dataclasses.replace(
      problem.scene,
      means=problem.scene.means.at[N_VALID:].set(
          jnp.asarray(rng.normal(0, 0.5, (N_INVALID, 3)) + [0, 0, 2.5], jnp.float32)),
      opacity_logits=problem.scene.opacity_logits.at[N_VALID:].set(5.0),
      sh=problem.scene.sh.at[N_VALID:].set(-1.0))
  a_scene, _, a_aux = _run(full_step, problem.scene, frames)
  b_scene, _, b_aux = _run(full_step, other, frames)
  assert float(a_aux["loss"]) == pytest.approx(float(b_aux["loss"]), abs=1e-7)
  for name in optimise.TRAINABLE:
    np.testing.assert_allclose(np.asarray(getattr(a_scene, name))[:N_VALID],
                               np.asarray(getattr(b_scene, name))[:N_VALID], atol=1e-7,
                               err_msg=name)


def test_per_leaf_learning_rates(problem, full_step):
  """Adam's first step moves each element by lr * |g| / (|g| + eps): at most lr, ~lr at best."""
  t = problem.targets
  frames = _frames(problem, [t[0], t[1], problem.noise[0]], [0, 1, 2], [1.0, 1.0, 0.0])
  new, _, _ = _run(full_step, problem.scene, frames)
  for name, lr in LRS:
    old = np.asarray(getattr(problem.scene, name))
    delta = np.abs(np.asarray(getattr(new, name), np.float64) - old)
    if lr == 0.0:
      np.testing.assert_array_equal(delta, 0.0, err_msg=name)
    else:
      # float32 rounding of old + update adds up to one ulp of the old value.
      assert np.all(delta <= lr + np.spacing(np.abs(old))), name
      assert delta.max() == pytest.approx(lr, rel=1e-3), name


def test_crop_size_keeps_the_aspect_and_whole_tile_offsets():
  cw, ch = optimise.crop_size(1200, 680, 100_000, 8)
  assert cw * ch <= 100_000 and (1200 - cw) % 8 == 0 and (680 - ch) % 8 == 0
  assert cw / ch == pytest.approx(1200 / 680, rel=0.03) and cw * ch > 90_000
  assert optimise.crop_size(600, 340, 0, 8) == (0, 0)  # crops off
  assert optimise.crop_size(256, 144, 100_000, 8) == (0, 0)  # small frames stay whole


def test_crop_origins_are_on_the_tile_grid_and_contain_the_focus():
  settings = dataclasses.replace(_settings(types.SimpleNamespace(
      tile_capacity=32, max_intersections=4096), 2), width=1200, height=680, crop_width=416,
      crop_height=232)
  focus = jnp.array([[1100.5, 300.5], [-1.0, -1.0]] * 200)
  origins = optimise._crop_origins  # pylint: disable=protected-access
  o = np.asarray(origins(jax.random.key(3), focus, settings))
  assert (o % 8 == 0).all() and (o >= 0).all()
  assert (o[:, 0] <= 1200 - 416).all() and (o[:, 1] <= 680 - 232).all()
  f = o[0::2]
  assert ((f[:, 0] <= 1100.5) & (1100.5 < f[:, 0] + 416)).all()
  assert ((f[:, 1] <= 300.5) & (300.5 < f[:, 1] + 232)).all()
  anywhere = o[1::2]  # no focus: the whole range is drawn
  assert anywhere[:, 0].min() < 100 and anywhere[:, 0].max() > 700


def test_cropped_loss_is_the_l1_on_each_frame_window(problem):
  """With crops, aux['loss'] is the L1 of the reference render on the drawn windows."""
  settings = dataclasses.replace(_settings(problem, 0), crop_width=16, crop_height=16)
  step_pair = optimise.make_optimise_step(settings, problem.cams[0].K)
  t = problem.targets
  focus = jnp.array([[-1.0, -1.0], [30.0, 20.0], [-1.0, -1.0]])
  frames = _frames(problem, t, [0, 1, 2], [1.0, 1.0, 1.0])._replace(focus=focus)
  key = 4
  _, _, aux = _run(step_pair, problem.scene, frames, key=key)
  origin = np.asarray(optimise._crop_origins(  # pylint: disable=protected-access
      jax.random.fold_in(jax.random.key(key), 1), focus, settings))
  assert origin[1, 0] == 16 and origin[1, 1] == 8  # the only windows holding (30, 20)
  l1 = []
  for i, (x, y) in enumerate(origin):
    full = _reference_rgb(problem.scene, problem.cams[i])
    l1.append(np.mean(np.abs(full[y:y + 16, x:x + 16] - t[i][y:y + 16, x:x + 16])))
  assert float(aux["loss"]) == pytest.approx(np.mean(l1), abs=1e-4)


def test_frozen_leaves_are_skipped_and_leave_the_others_unchanged(problem, full_step):
  """A leaf with learning rate 0 is not differentiated (and has no Adam moments); the
  other leaves' first step is the same as with every leaf trained."""
  frozen = tuple((k, 0.0 if k in ("means", "quats", "log_scales") else lr) for k, lr in LRS)
  settings = dataclasses.replace(_settings(problem, 0), lrs=frozen)
  pair = optimise.make_optimise_step(settings, problem.cams[0].K)
  t = problem.targets
  frames = _frames(problem, [t[0], t[1], problem.noise[0]], [0, 1, 2], [1.0, 1.0, 0.0])
  new_frozen, state, _ = _run(pair, problem.scene, frames)
  new_all, _, _ = _run(full_step, problem.scene, frames)
  for name in ("means", "quats", "log_scales"):
    np.testing.assert_array_equal(np.asarray(getattr(new_frozen, name)),
                                  np.asarray(getattr(problem.scene, name)), err_msg=name)
  for name, lr in frozen:
    if lr:
      np.testing.assert_allclose(np.asarray(getattr(new_frozen, name)),
                                 np.asarray(getattr(new_all, name)), rtol=1e-6, atol=1e-7,
                                 err_msg=name)
  n_state = sum(x.size for x in jax.tree_util.tree_leaves(state))
  n_live = sum(np.asarray(getattr(problem.scene, k)).size for k, lr in frozen if lr)
  assert n_state <= 2 * n_live + 16  # Adam's two moments of the live leaves (+ counts)


# --- loss and optimiser by name ---------------------------------------------------------


def _pre_registry_step(settings, K):
  """The step as it was before the loss and optimiser became choices (whole frames, all
  slots): per-leaf optax.adam, the weighted mean of per-frame L1, only live leaves
  differentiated. The `l1` / `adam` choice must reproduce it bit for bit."""
  lrs = dict(settings.lrs)
  optimiser = optax.multi_transform(
      {k: optax.adam(lrs[k]) if lrs[k] else optax.set_to_zero() for k in optimise.TRAINABLE},
      {k: k for k in optimise.TRAINABLE})
  background = jnp.asarray(settings.background, jnp.float32)

  def loss_fn(params, scene, frames):
    scene = dataclasses.replace(scene, **params)

    def render(viewmat, k):
      out = rasterizer.rasterize(*gs.activated(scene), viewmat, k, width=settings.width,
                                 height=settings.height, sh_degree=scene.sh_degree,
                                 background=background, tile_size=settings.tile_size,
                                 eps2d=settings.eps2d, tile_capacity=settings.tile_capacity,
                                 max_intersections=settings.max_intersections,
                                 max_visible=settings.max_visible)
      return out.rgb, out.overflow

    f = frames.weights.shape[0]
    ks = jnp.broadcast_to(jnp.asarray(K, jnp.float32), (f, 3, 3))
    rgb, overflow = jax.vmap(render)(frames.viewmats, ks)
    l1 = jnp.mean(jnp.abs(rgb - frames.targets), axis=(1, 2, 3))
    return jnp.sum(frames.weights * l1) / jnp.sum(frames.weights), jnp.max(overflow)

  live = tuple(k for k, lr in settings.lrs if lr)

  def step(scene, opt_state, frames, key):
    del key
    params = optimise.trainable(scene)
    (loss, overflow), grads = jax.value_and_grad(loss_fn, has_aux=True)(
        {k: params[k] for k in live}, scene, frames)
    grads = {k: grads[k] if k in grads else jnp.zeros_like(v) for k, v in params.items()}
    updates, opt_state = optimiser.update(grads, opt_state, params)
    params = optax.apply_updates(params, updates)
    return dataclasses.replace(scene, **params), opt_state, {"loss": loss, "overflow": overflow}

  return optimiser, jax.jit(step, donate_argnums=(0, 1))


def test_l1_adam_choice_reproduces_the_pre_registry_step_bit_for_bit(problem, full_step):
  t = problem.targets
  frames = _frames(problem, [t[0], t[1], problem.noise[0]], [0, 1, 2], [1.0, 3.0, 0.5])
  reference = _pre_registry_step(_settings(problem, 0), problem.cams[0].K)
  ours, ours_aux = _iterate(full_step, problem.scene, frames, 3)
  theirs, theirs_aux = _iterate(reference, problem.scene, frames, 3)
  _assert_same_step((ours, ours_aux), (theirs, theirs_aux))
  assert not np.array_equal(np.asarray(ours.means), np.asarray(problem.scene.means))


def test_l1_dssim_step_loss_is_the_weighted_3dgs_loss_of_the_reference_render(problem):
  settings = dataclasses.replace(_settings(problem, 0), loss="l1_dssim", ssim_weight=0.3)
  pair = optimise.make_optimise_step(settings, problem.cams[0].K)
  t = problem.targets
  frames = _frames(problem, [t[0], t[1], problem.noise[0]], [0, 1, 2], [1.0, 3.0, 0.0])
  _, _, aux = _run(pair, problem.scene, frames)
  want = []
  for i in (0, 1):
    rgb = _reference_rgb(problem.scene, problem.cams[i])
    want.append(0.7 * np.mean(np.abs(rgb - t[i]))
                + 0.3 * (1 - float(losses.ssim_3dgs(jnp.asarray(rgb, jnp.float32), t[i]))))
  assert float(aux["loss"]) == pytest.approx((want[0] + 3.0 * want[1]) / 4.0, abs=3e-5)
  l1_only = _run(optimise.make_optimise_step(_settings(problem, 0), problem.cams[0].K),
                 problem.scene, frames)[2]
  assert float(aux["loss"]) != pytest.approx(float(l1_only["loss"]), abs=1e-3)


def test_a_registered_optimizer_is_applied_per_leaf_at_its_rate(problem):
  """SGD moves a leaf by -lr * gradient: ten times the sh rate, ten times the sh step, the
  other leaves' steps unchanged (and no optimiser state at all, unlike Adam's moments)."""
  optimise.register_optimizer("test_sgd", optax.sgd)
  t = problem.targets
  frames = _frames(problem, [t[0], t[1], problem.noise[0]], [0, 1, 2], [1.0, 1.0, 0.0])
  try:
    new = {}
    for scale in (1.0, 10.0):
      lrs = tuple((k, lr * scale if k == "sh" else lr) for k, lr in LRS)
      settings = dataclasses.replace(_settings(problem, 0), optimizer="test_sgd", lrs=lrs)
      pair = optimise.make_optimise_step(settings, problem.cams[0].K)
      assert not jax.tree_util.tree_leaves(pair[0].init(optimise.trainable(problem.scene)))
      new[scale] = _run(pair, problem.scene, frames)[0]
  finally:
    del optimise.OPTIMIZERS["test_sgd"]
  for name, lr in LRS:
    old = np.asarray(getattr(problem.scene, name), np.float64)
    step1, step10 = (np.asarray(getattr(new[s], name), np.float64) - old for s in (1.0, 10.0))
    if lr == 0.0:
      np.testing.assert_array_equal(step1, 0.0, err_msg=name)
    elif name == "sh":
      assert np.abs(step1).max() > 0
      np.testing.assert_allclose(step10, 10.0 * step1, rtol=1e-3, atol=1e-6, err_msg=name)
    else:
      np.testing.assert_array_equal(step10, step1, err_msg=name)


def test_unknown_optimizer_and_bad_config_are_user_errors():
  with pytest.raises(UserError, match=r"unknown optimise.optimizer 'adamw2'.*'adam'"):
    optimise.make_optimiser(LRS, "adamw2")
  ok = dict(loss="l1", optimizer="adam", ssim_weight=0.2)
  optimise.check_config(types.SimpleNamespace(**ok))
  for bad, match in ((dict(loss="ssim"), "optimise.loss"),
                     (dict(optimizer="lion"), "optimise.optimizer"),
                     (dict(ssim_weight=1.5), "ssim_weight"),
                     (dict(ssim_weight="0.2"), "ssim_weight")):
    with pytest.raises(UserError, match=match):
      optimise.check_config(types.SimpleNamespace(**{**ok, **bad}))


def test_the_pipeline_checks_the_loss_and_optimizer_before_any_work():
  from configs import default  # pylint: disable=g-import-not-at-top
  from fd_jax.completion import pipeline  # pylint: disable=g-import-not-at-top
  c = default.get_config()
  assert (c.optimise.loss, c.optimise.optimizer, c.optimise.ssim_weight) == ("l1", "adam", 0.2)
  pipeline.validate_config(c)
  for field, value, match in (("loss", "l3", "unknown optimise.loss 'l3'"),
                              ("optimizer", "lion", "unknown optimise.optimizer 'lion'"),
                              ("ssim_weight", -0.1, "ssim_weight=-0.1")):
    bad = default.get_config()
    bad.optimise[field] = value
    with pytest.raises(UserError, match=match):
      pipeline.validate_config(bad)


def _side_scene():
  """`_scene()` with a third of its valid Gaussians moved off the image (to the side of
  the camera), so that windows see a part of the scene only."""
  scene = _scene(seed=3)
  off = (np.arange(scene.capacity) % 3 == 0) & np.asarray(scene.valid)
  means = np.asarray(scene.means).copy()
  means[off, 0] += 3.0 * means[off, 2]
  return dataclasses.replace(scene, means=jnp.asarray(means))


def test_touching_holds_every_gaussian_that_draws_a_pixel(problem):
  """A Gaussian that reaches alpha >= 1/255 at some pixel of the window (a float64
  reference render of it alone) is `touching`; one that is not gets no gradient."""
  scene, cam = _side_scene(), problem.cams[1]
  hit = np.asarray(optimise.touching(*gs.activated(scene)[:4], cam.viewmat, cam.K, width=W,
                                     height=H, tile_size=8, eps2d=0.3))
  assert 0 < hit.sum() < N_VALID  # some, not all
  means, quats, scales, opacities, sh = (np.asarray(a, np.float64) for a in gs.activated(scene))
  for i in range(scene.capacity):
    alone = ref.reference_rasterize(means[i:i + 1], quats[i:i + 1], scales[i:i + 1],
                                    opacities[i:i + 1], sh[i:i + 1], np.asarray(cam.viewmat),
                                    np.asarray(cam.K), width=W, height=H, sh_degree=0,
                                    eps2d=0.3)["alpha"]
    if alone.max() >= 1.0 / 255.0:
      assert hit[i], i
  assert not hit[~np.asarray(scene.valid)].any()  # invalid slots have opacity 0

  def loss(sh):
    m, q, s, o, _ = gs.activated(scene)
    return jnp.sum(rasterizer.rasterize(m, q, s, o, sh, cam.viewmat, cam.K, width=W, height=H,
                                        sh_degree=0, eps2d=0.3, tile_size=8).rgb)
  grad = np.asarray(jax.grad(loss)(scene.sh))
  assert not grad[~hit].any() and grad[hit].any()


def test_touching_rows_gathers_in_index_order_and_counts_what_does_not_fit(problem):
  scene, cam = _side_scene(), problem.cams[0]
  arrays = gs.activated(scene)
  hit = np.asarray(optimise.touching(*arrays[:4], cam.viewmat, cam.K, width=W, height=H,
                                     tile_size=8, eps2d=0.3))
  n = int(hit.sum())
  rows, dropped = optimise.touching_rows(arrays, jnp.asarray(hit), size=n + 5)
  assert int(dropped) == 0
  for got, full in zip(rows, arrays):
    assert got.shape == (n + 5,) + full.shape[1:]
    np.testing.assert_array_equal(np.asarray(got[:n]), np.asarray(full)[hit])
    assert np.isfinite(np.asarray(got)).all()
  assert not np.asarray(rows[3][n:]).any()  # padding: opacity 0
  _, dropped = optimise.touching_rows(arrays, jnp.asarray(hit), size=n - 3)
  assert int(dropped) == 3


FROZEN_GEOMETRY = (("means", 0.0), ("quats", 0.0), ("log_scales", 0.0),
                   ("opacity_logits", 2e-2), ("sh", 5e-2))


@pytest.mark.parametrize("lrs", [FROZEN_GEOMETRY, LRS], ids=["colours", "geometry"])
@pytest.mark.parametrize("frames_per_iter", [1, 2, 0])
def test_visible_only_step_equals_the_whole_scene_step(problem, frames_per_iter, lrs):
  """Windows of a scene partly off screen: rendering each window from its touching
  Gaussians gives the same losses, scenes and Adam states as the whole scene's render,
  three steps in a row, with the geometry frozen (the pipeline's photographs) or
  trained: bit for bit with one frame per step and the geometry frozen on the native
  kernels (their backward sums each Gaussian's gradient in a fixed order); else to
  float32 rounding (the frames' gradients, and the means' paths, are summed in another
  order; the XLA paths' scatter-adds are ordered by the compiler: jax 0.8.0 differs from
  the whole scene's step in the last bit of 13 of 336 values)."""
  scene = _side_scene()
  means, quats, scales, opacities, _ = gs.activated(scene)
  visible = max(rasterizer.plan_capacity(means, quats, scales, opacities, c.viewmat, c.K,
                                         width=W, height=H, tile_size=8, eps2d=0.3,
                                         window=(16, 16)).max_visible for c in problem.cams)
  visible = min(visible, 64)  # below the scene's 112 slots, above any window's need
  base = dataclasses.replace(_settings(problem, frames_per_iter), lrs=lrs, crop_width=16,
                             crop_height=16, max_visible=visible)
  t = problem.targets
  frames = _frames(problem, [t[0], t[1], problem.noise[0]], [0, 1, 2], [1.0, 3.0, 0.5])
  runs = []
  for visible_only in (False, True):
    settings = dataclasses.replace(base, visible_only=visible_only)
    optimiser, step = optimise.make_optimise_step(settings, problem.cams[0].K)
    s = _copy(scene)
    state = optimiser.init(optimise.trainable(s))
    for i in range(3):
      s, state, aux = step(s, state, frames, jax.random.key(i))
      assert int(aux["overflow"]) == 0
    runs.append((s, state, float(aux["loss"])))
  (whole, whole_state, whole_loss), (ours, ours_state, ours_loss) = runs
  exact = (frames_per_iter == 1 and lrs is FROZEN_GEOMETRY
           and native.backend() == "native")
  for a, b in zip(jax.tree_util.tree_leaves((whole, whole_state)),
                  jax.tree_util.tree_leaves((ours, ours_state))):
    if exact:
      np.testing.assert_array_equal(np.asarray(b), np.asarray(a))
    else:
      np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-7)
  assert ours_loss == whole_loss if exact else ours_loss == pytest.approx(whole_loss, rel=1e-6)
  assert not np.array_equal(np.asarray(ours.sh), np.asarray(scene.sh))
