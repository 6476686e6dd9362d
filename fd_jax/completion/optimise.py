"""Merge optimisation: Adam over every Gaussian parameter against all frames so far.

  Frames live in fixed-size stacks so the jitted step never retraces as frames are added:
    targets [F, H, W, 3] float32, viewmats [F, 4, 4], weights [F] (0 = unused slot).
  Loss = sum_f w_f * mean |render_f - target_f| / sum_f w_f   (L1 averaged over frames),
  over `frames_per_iter` frames drawn per step with probability proportional to w
  (all F frames when it is 0); the `newest` frame, when set, is always one of them. Trainable leaves: means, quats, log_scales,
  opacity_logits, sh; `valid` is fixed.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import rasterizer

__all__ = ["Frames", "OptimiseSettings", "make_optimiser", "make_optimise_step", "trainable"]

TRAINABLE = ("means", "quats", "log_scales", "opacity_logits", "sh")


class Frames(NamedTuple):
  targets: jax.Array  # [F, H, W, 3]
  viewmats: jax.Array  # [F, 4, 4]
  weights: jax.Array  # [F]
  # Slot always rendered when sampling (the frame just merged, whose new Gaussians
  # need fitting most); -1 = none.
  newest: jax.Array | int = -1


@dataclasses.dataclass(frozen=True)
class OptimiseSettings:
  """Plain, hashable values the jitted step closes over (never a ConfigDict)."""
  lrs: tuple  # ((leaf name, learning rate), ...)
  width: int
  height: int
  tile_size: int
  eps2d: float
  tile_capacity: int
  max_intersections: int
  frames_per_iter: int
  background: tuple


def trainable(scene: gs.GaussianScene) -> dict:
  return {k: getattr(scene, k) for k in TRAINABLE}


def make_optimiser(lrs) -> optax.GradientTransformation:
  lrs = dict(lrs)
  return optax.multi_transform({k: optax.adam(lrs[k]) for k in TRAINABLE},
                               {k: k for k in TRAINABLE})


def make_optimise_step(settings: OptimiseSettings, K: jax.Array):
  """Returns a jitted `step(scene, opt_state, frames, key) -> (scene, opt_state, aux)`.

  aux = {"loss": scalar, "overflow": max dropped intersections over rendered frames}.
  The scene and optimiser state buffers are donated.
  """
  optimiser = make_optimiser(settings.lrs)
  background = jnp.asarray(settings.background, jnp.float32)

  def render_frame(scene, viewmat):
    means, quats, scales, opacities, sh = gs.activated(scene)
    out = rasterizer.rasterize(means, quats, scales, opacities, sh, viewmat, K,
                               width=settings.width, height=settings.height,
                               sh_degree=scene.sh_degree, background=background,
                               tile_size=settings.tile_size, eps2d=settings.eps2d,
                               tile_capacity=settings.tile_capacity,
                               max_intersections=settings.max_intersections)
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
    rgb, overflow = jax.vmap(render_frame, in_axes=(None, 0))(scene, frames.viewmats[idx])
    l1 = jnp.mean(jnp.abs(rgb - frames.targets[idx]), axis=(1, 2, 3))
    return jnp.sum(weights * l1) / jnp.sum(weights), jnp.max(overflow)

  def step(scene, opt_state, frames, key):
    params = trainable(scene)
    (loss, overflow), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, scene, frames,
                                                                        key)
    updates, opt_state = optimiser.update(grads, opt_state, params)
    params = optax.apply_updates(params, updates)
    return dataclasses.replace(scene, **params), opt_state, {"loss": loss, "overflow": overflow}

  return optimiser, jax.jit(step, donate_argnums=(0, 1))
