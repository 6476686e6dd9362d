"""Merge optimisation: Adam over every Gaussian parameter against all frames so far.

  Frames live in fixed-size stacks so the jitted step never retraces as frames are added:
    targets [F, H, W, 3] float32, viewmats [F, 4, 4], weights [F] (0 = unused slot).
  Loss = sum_f w_f * mean |render_f - target_f| / sum_f w_f   (L1 averaged over frames),
  over `frames_per_iter` frames drawn per step with probability proportional to w
  (all F frames when it is 0); the `newest` frame, when set, is always one of them.
  Trainable leaves: means, quats, log_scales, opacity_logits, sh; `valid` is fixed.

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
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import rasterizer

__all__ = ["Frames", "OptimiseSettings", "make_optimiser", "make_optimise_step", "trainable",
           "crop_size"]

TRAINABLE = ("means", "quats", "log_scales", "opacity_logits", "sh")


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


def trainable(scene: gs.GaussianScene) -> dict:
  return {k: getattr(scene, k) for k in TRAINABLE}


def make_optimiser(lrs) -> optax.GradientTransformation:
  """Adam per leaf; a leaf with learning rate 0 is frozen (no moments, zero updates)."""
  lrs = dict(lrs)
  return optax.multi_transform(
      {k: optax.adam(lrs[k]) if lrs[k] else optax.set_to_zero() for k in TRAINABLE},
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
  The scene and optimiser state buffers are donated.
  """
  optimiser = make_optimiser(settings.lrs)
  background = jnp.asarray(settings.background, jnp.float32)

  cropped = bool(settings.crop_width and settings.crop_height)
  width = settings.crop_width if cropped else settings.width
  height = settings.crop_height if cropped else settings.height

  def render_frame(scene, viewmat, k):
    means, quats, scales, opacities, sh = gs.activated(scene)
    out = rasterizer.rasterize(means, quats, scales, opacities, sh, viewmat, k,
                               width=width, height=height,
                               sh_degree=scene.sh_degree, background=background,
                               tile_size=settings.tile_size, eps2d=settings.eps2d,
                               tile_capacity=settings.tile_capacity,
                               max_intersections=settings.max_intersections,
                               max_visible=settings.max_visible)
    return out.rgb, out.overflow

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
    l1 = jnp.mean(jnp.abs(rgb - targets), axis=(1, 2, 3))
    return jnp.sum(weights * l1) / jnp.sum(weights), jnp.max(overflow)

  # Only leaves with a learning rate are differentiated: with the geometry frozen the
  # projection's backward (means, rotations, scales) is not computed at all.
  live = tuple(k for k, lr in settings.lrs if lr)

  def step(scene, opt_state, frames, key):
    params = trainable(scene)
    (loss, overflow), grads = jax.value_and_grad(loss_fn, has_aux=True)(
        {k: params[k] for k in live}, scene, frames, key)
    grads = {k: grads[k] if k in grads else jnp.zeros_like(v) for k, v in params.items()}
    updates, opt_state = optimiser.update(grads, opt_state, params)
    params = optax.apply_updates(params, updates)
    return dataclasses.replace(scene, **params), opt_state, {"loss": loss, "overflow": overflow}

  return optimiser, jax.jit(step, donate_argnums=(0, 1))
