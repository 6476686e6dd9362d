"""Merge optimisation: an optimiser over every Gaussian parameter against all frames so far.

  Frames live in fixed-size stacks so the jitted step never retraces as frames are added:
    targets [F, H, W, 3] float32, viewmats [F, 4, 4], weights [F] (0 = unused slot).
  Loss = sum_f w_f * loss(render_f, target_f) / sum_f w_f   (averaged over frames), with
  `loss` named by `settings.loss` (`fd_jax.completion.losses`: L1 by default, the
  published loss; or L1 + D-SSIM as in 3DGS), over `frames_per_iter` frames drawn per
  step with probability proportional to w (all F frames when it is 0); the `newest`
  frame, when set, is always one of them.
  Trainable leaves: means, quats, log_scales, opacity_logits, sh; `valid` is fixed.

  Optimisers: OPTIMIZERS maps `settings.optimizer` to `factory(learning_rate) ->
  optax.GradientTransformation` (`adam`: optax.adam, the published optimiser). Each leaf
  gets its own transformation at its own learning rate (`settings.lrs`); a leaf with rate
  0 is frozen. `register_optimizer(name, factory)` adds one.

  Crops (`crop_width` x `crop_height` > 0): each drawn frame is rendered, and scored, in
  a window of that size only (random patches, as in patch-based NeRF / 3DGS training),
  which divides the compositing work by the area ratio. Windows start on the tile grid
  (so each of their tiles is a tile of the whole frame, and the frame's capacities
  hold), anywhere in the frame, or, for a frame with a `focus` point (the centre of the
  hole it filled), so that they contain it. The 1.3x field-of-view clamp of the
  projection then refers to the window: only Gaussians far outside it are affected.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax

from fd_jax import backends
from fd_jax.completion import losses
from fd_jax.errors import UserError
from fd_jax.splatting import binning
from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import projection
from fd_jax.splatting import rasterizer

__all__ = ["Frames", "OptimiseSettings", "OPTIMIZERS", "register_optimizer",
           "check_optimizer_name", "check_config", "make_optimiser", "make_optimise_step",
           "trainable", "crop_size", "touching", "touching_rows"]

TRAINABLE = ("means", "quats", "log_scales", "opacity_logits", "sh")

# The "optimizer" registry of `fd_jax.backends.register` (one table for every kind).
OPTIMIZERS: dict[str, Callable[[float], optax.GradientTransformation]] = (
    backends.registered("optimizer"))
OPTIMIZERS.setdefault("adam", optax.adam)


def register_optimizer(name: str, factory: Callable[[float], optax.GradientTransformation],
                       *, overwrite: bool = False) -> Callable:
  """`backends.register("optimizer", name, factory)`: `factory(learning_rate)` -> an optax
  transformation (one per trainable leaf, each at the leaf's learning rate); an existing
  name only with `overwrite=True`."""
  return backends.register("optimizer", name, factory, overwrite=overwrite)


def check_optimizer_name(name: str) -> None:
  """An unknown `optimise.optimizer` is a UserError listing the known ones."""
  if name not in OPTIMIZERS:
    raise UserError(f"unknown optimise.optimizer {name!r}; choose one of {sorted(OPTIMIZERS)} "
                    "or add one with fd_jax.completion.optimise.register_optimizer")


class Frames(NamedTuple):
  targets: jax.Array  # [F, H, W, 3]
  viewmats: jax.Array  # [F, 4, 4]
  weights: jax.Array  # [F]
  # Slot always rendered when sampling (the frame just merged, whose new Gaussians
  # need fitting most); -1 = none.
  newest: jax.Array | int = -1
  # [F, 2] float32 (x, y) pixel each frame's crops contain; negative = anywhere.
  focus: jax.Array | None = None


@dataclasses.dataclass(frozen=True)
class OptimiseSettings:
  """Plain, hashable values the jitted step closes over (never a ConfigDict)."""
  lrs: tuple  # ((leaf name, learning rate), ...)
  width: int
  height: int
  tile_size: int
  eps2d: float
  tile_capacity: int
  max_intersections: int  # of a window when cropped (plan_capacity(..., window=...))
  frames_per_iter: int
  background: tuple
  crop_width: int = 0  # 0 = whole frames
  crop_height: int = 0
  max_visible: int = 0  # Gaussians that touch a rendered frame or window; 0 = all
  # Render each frame from the Gaussians that touch it only (needs max_visible > 0).
  visible_only: bool = False
  # A step that drops intersections (overflow > 0) leaves scene and state unchanged, so
  # the caller can plan a larger capacity and repeat it (`stages.fit`).
  skip_overflow: bool = False
  # Names in losses.LOSSES / OPTIMIZERS and the D-SSIM weight (config.optimise's fields;
  # no defaults here, configs/default.py holds them).
  loss: str = dataclasses.field(kw_only=True)
  optimizer: str = dataclasses.field(kw_only=True)
  ssim_weight: float = dataclasses.field(kw_only=True)


def check_config(optimise_cfg) -> None:
  """`config.optimise`'s loss, optimiser and D-SSIM weight, checked before any work."""
  losses.check_loss_name(optimise_cfg.loss)
  check_optimizer_name(optimise_cfg.optimizer)
  w = optimise_cfg.ssim_weight
  if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0.0 <= w <= 1.0:
    raise UserError(f"optimise.ssim_weight={w!r} must be a number in [0, 1] (3DGS uses 0.2)")


def trainable(scene: gs.GaussianScene) -> dict:
  return {k: getattr(scene, k) for k in TRAINABLE}


def make_optimiser(lrs, name: str) -> optax.GradientTransformation:
  """OPTIMIZERS[name] per leaf at its learning rate; a leaf with learning rate 0 is
  frozen (no optimiser state, zero updates)."""
  check_optimizer_name(name)
  lrs, factory = dict(lrs), OPTIMIZERS[name]
  return optax.multi_transform(
      {k: factory(lrs[k]) if lrs[k] else optax.set_to_zero() for k in TRAINABLE},
      {k: k for k in TRAINABLE})


def crop_size(width: int, height: int, max_pixels: int, tile_size: int) -> tuple[int, int]:
  """The largest window of the frame's aspect with at most `max_pixels` pixels whose
  offsets from the frame's edges are whole tiles (0, 0 when the frame is that small)."""
  if not max_pixels or width * height <= max_pixels:
    return 0, 0
  s = (max_pixels / (width * height)) ** 0.5
  cw = width - tile_size * -(-(width - s * width) // tile_size)
  ch = height - tile_size * -(-(height - s * height) // tile_size)
  return max(int(cw), tile_size), max(int(ch), tile_size)


# Values of a gathered slot past the scene's end (`touching_rows`' padding): finite, with
# opacity 0, so it renders nothing and gets zero gradients.
_PAD = (0.0, 1.0, 1.0, 0.0, 0.0)  # means, quats, scales, opacities, colours / SH


def touching(means, quats, scales, opacities, viewmat, K, *, width: int, height: int,
             tile_size: int, eps2d: float) -> jax.Array:
  """bool [N]: the Gaussians (activated arrays, as `rasterizer.rasterize` takes them)
  the rasterizer would bin at this camera: those whose alpha >= 1/255 box meets a tile
  of the width x height image. No gradient flows through it."""
  sg = jax.lax.stop_gradient
  proj = projection.project(sg(means), sg(quats), sg(scales), sg(opacities), viewmat, K,
                            width=width, height=height, eps2d=eps2d)
  return binning.tile_ranges(proj, width, height, tile_size)[2] > 0


def touching_rows(arrays, hit, *, size: int):
  """(the rows of `arrays` (means, quats, scales, opacities, colours, each [N, ...])
  where `hit`, in index order, in `size` rows (the rest padding that renders nothing),
  the number of hit rows that did not fit (int32)).

  Differentiable: the gradient with respect to `arrays` of a loss on the rows is theirs
  scattered back (zero elsewhere)."""
  n = hit.shape[0]
  (ids,) = jnp.nonzero(hit, size=size, fill_value=n)
  rows = tuple(x.at[ids].get(mode="fill", fill_value=v) for x, v in zip(arrays, _PAD))
  return rows, jnp.maximum(jnp.sum(hit, dtype=jnp.int32) - size, 0)


def _crop_origins(key, focus, settings: OptimiseSettings):
  """Tile-aligned window origins [n, 2] int32, containing `focus` where it is >= 0."""
  ts = settings.tile_size
  size = jnp.array([settings.crop_width, settings.crop_height], jnp.float32)
  full = jnp.array([settings.width, settings.height], jnp.float32)
  top = jnp.floor((full - size) / ts)  # largest origin, in tiles
  has = focus >= 0
  lo = jnp.where(has, jnp.clip(jnp.ceil((focus - size + 1) / ts), 0, top), 0)
  hi = jnp.where(has, jnp.clip(jnp.floor(focus / ts), 0, top), top)
  u = jax.random.uniform(key, focus.shape)
  tiles = jnp.clip(jnp.floor(lo + u * (hi - lo + 1)), lo, hi)
  return (tiles * ts).astype(jnp.int32)


def make_optimise_step(settings: OptimiseSettings, K: jax.Array):
  """Returns a jitted `step(scene, opt_state, frames, key) -> (scene, opt_state, aux)`.

  aux = {"loss": scalar, "overflow": max dropped intersections over rendered frames}.
  The scene and optimiser state buffers are donated. With `settings.skip_overflow` a
  step whose overflow is > 0 returns them unchanged. The loss and the optimiser are
  those `settings` names; the step closes over them (one compiled program per settings).
  """
  optimiser = make_optimiser(settings.lrs, settings.optimizer)
  frame_loss = jax.vmap(losses.make_loss(settings))
  background = jnp.asarray(settings.background, jnp.float32)

  cropped = bool(settings.crop_width and settings.crop_height)
  width = settings.crop_width if cropped else settings.width
  height = settings.crop_height if cropped else settings.height

  visible_only = bool(settings.visible_only and settings.max_visible)

  def render_frame(scene, viewmat, k):
    means, quats, scales, opacities, sh = gs.activated(scene)
    dropped = jnp.int32(0)
    if visible_only and settings.max_visible < scene.capacity:
      # Gathered after the activation, so that the frames' gradients are summed before
      # its backward, as with the whole scene (the same bits).
      hit = touching(means, quats, scales, opacities, viewmat, k, width=width,
                     height=height, tile_size=settings.tile_size, eps2d=settings.eps2d)
      (means, quats, scales, opacities, sh), dropped = touching_rows(
          (means, quats, scales, opacities, sh), hit, size=settings.max_visible)
    out = rasterizer.rasterize(means, quats, scales, opacities, sh, viewmat, k,
                               width=width, height=height,
                               sh_degree=scene.sh_degree, background=background,
                               tile_size=settings.tile_size, eps2d=settings.eps2d,
                               tile_capacity=settings.tile_capacity,
                               max_intersections=settings.max_intersections,
                               max_visible=0 if visible_only else settings.max_visible)
    return out.rgb, out.overflow + dropped

  def loss_fn(params, scene, frames, key):
    scene = dataclasses.replace(scene, **params)
    f = frames.weights.shape[0]
    if settings.frames_per_iter and settings.frames_per_iter < f:
      newest = jnp.asarray(frames.newest, jnp.int32)
      p = jnp.where(jnp.arange(f) == newest, 0.0, frames.weights)
      p = jnp.where(jnp.sum(p) > 0, p, frames.weights)
      idx = jax.random.choice(key, f, (settings.frames_per_iter,), replace=False,
                              p=p / jnp.sum(p))
      idx = jnp.where(newest >= 0, idx.at[0].set(newest), idx)
      # Drawn with probability ~ w, so each drawn frame counts equally. With fewer
      # positive frames than draws, the zero-weight slots drawn last count for nothing.
      weights = (frames.weights[idx] > 0).astype(jnp.float32)
    else:
      idx = jnp.arange(f)
      weights = frames.weights
    targets = frames.targets[idx]
    ks = jnp.broadcast_to(jnp.asarray(K, jnp.float32), (idx.shape[0], 3, 3))
    if cropped:
      focus = (jnp.full((f, 2), -1.0) if frames.focus is None else frames.focus)[idx]
      origin = _crop_origins(jax.random.fold_in(key, 1), focus, settings)  # [n, 2] int32
      ks = ks.at[:, 0, 2].add(-origin[:, 0]).at[:, 1, 2].add(-origin[:, 1])
      targets = jax.vmap(lambda t, o: jax.lax.dynamic_slice(
          t, (o[1], o[0], 0), (height, width, 3)))(targets, origin)
    rgb, overflow = jax.vmap(render_frame, in_axes=(None, 0, 0))(scene, frames.viewmats[idx], ks)
    per_frame = frame_loss(rgb, targets)
    return jnp.sum(weights * per_frame) / jnp.sum(weights), jnp.max(overflow)

  # Only leaves with a learning rate are differentiated: with the geometry frozen the
  # projection's backward (means, rotations, scales) is not computed at all.
  live = tuple(k for k, lr in settings.lrs if lr)

  def step(scene, opt_state, frames, key):
    params = trainable(scene)
    (loss, overflow), grads = jax.value_and_grad(loss_fn, has_aux=True)(
        {k: params[k] for k in live}, scene, frames, key)
    grads = {k: grads[k] if k in grads else jnp.zeros_like(v) for k, v in params.items()}
    updates, new_state = optimiser.update(grads, opt_state, params)
    new_scene = dataclasses.replace(scene, **optax.apply_updates(params, updates))
    if settings.skip_overflow:
      new_scene, new_state = jax.lax.cond(overflow > 0, lambda: (scene, opt_state),
                                          lambda: (new_scene, new_state))
    return new_scene, new_state, {"loss": loss, "overflow": overflow}

  return optimiser, jax.jit(step, donate_argnums=(0, 1))
