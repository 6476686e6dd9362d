"""Photometric losses of the merge optimisation, by name (`config.optimise.loss`).

  A loss function takes one frame's render and its target, both float32 [H, W, 3] in
  [0, 1] (the whole frame, or the window the step renders when it crops), and returns a
  scalar; the step averages it over the drawn frames with their weights
  (`fd_jax.completion.optimise`). It must be a pure jnp function: it is traced once into
  the jitted step, and differentiated with respect to the render.

  LOSSES maps a name to a factory `factory(settings) -> loss function`, called once on the
  host when the step is built; `settings` is the step's `optimise.OptimiseSettings`
  (plain, hashable values: read e.g. `settings.ssim_weight` there, never a ConfigDict).
  It is the "loss" registry of `fd_jax.backends.register` (one table for every kind):
  `backends.register("loss", name, factory)` or `register_loss(name, factory)` adds one;
  `check_loss_name` validates a config's name.

    l1        mean |render - target| (FlashDreamer's loss).
    l1_dssim  (1 - w) L1 + w (1 - SSIM), w = `optimise.ssim_weight` (3DGS: 0.2).

  SSIM is computed as 3DGS computes it: an 11 x 11 Gaussian window of sigma 1.5 (applied
  as two separable 1-D passes), zero padding of 5 px so the map has the image's size,
  C1 = 0.01^2, C2 = 0.03^2 (data range 1), the map averaged over pixels and channels.
  (`fd_jax.evaluation.metrics.ssim`, the metric, uses 'valid' filtering instead: the
  two agree on pixels at least 5 px from the border.)
"""

from __future__ import annotations

from typing import Callable, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from fd_jax import backends
from fd_jax.errors import UserError

__all__ = ["LossFn", "LOSSES", "register_loss", "check_loss_name", "make_loss", "l1",
           "l1_dssim", "ssim_3dgs", "ssim_map_3dgs"]

# The SSIM definition (Wang et al. 2004, as 3DGS uses it), not tunables.
_WINDOW, _SIGMA, _K1, _K2 = 11, 1.5, 0.01, 0.03


class LossFn(Protocol):

  def __call__(self, render: jax.Array, target: jax.Array) -> jax.Array:
    """render, target [H, W, 3] float32 -> scalar loss (lower is better)."""


def l1(render, target) -> jax.Array:
  """Mean absolute error over pixels and channels."""
  return jnp.mean(jnp.abs(render - target))


def _gaussian_window() -> np.ndarray:
  x = np.arange(_WINDOW) - (_WINDOW - 1) / 2
  g = np.exp(-0.5 * (x / _SIGMA) ** 2)
  return g / g.sum()


def _blur(x):
  """[H, W, C] filtered by the 2-D Gaussian window, zero padded to the same size."""
  w = jnp.asarray(_gaussian_window(), x.dtype)
  k, pad = _WINDOW, _WINDOW // 2
  y = jnp.moveaxis(x, -1, 0)[:, None]  # [C, 1, H, W]
  y = jax.lax.conv_general_dilated(y, w.reshape(1, 1, k, 1), (1, 1), ((pad, pad), (0, 0)))
  y = jax.lax.conv_general_dilated(y, w.reshape(1, 1, 1, k), (1, 1), ((0, 0), (pad, pad)))
  return jnp.moveaxis(y[:, 0], 0, -1)


def ssim_map_3dgs(a, b) -> jax.Array:
  """Per-pixel SSIM [H, W, C] of two [H, W, C] images in [0, 1] (3DGS's definition)."""
  mu_a, mu_b = _blur(a), _blur(b)
  var_a = _blur(a * a) - mu_a ** 2
  var_b = _blur(b * b) - mu_b ** 2
  cov = _blur(a * b) - mu_a * mu_b
  c1, c2 = _K1 ** 2, _K2 ** 2
  return ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / (
      (mu_a ** 2 + mu_b ** 2 + c1) * (var_a + var_b + c2))


def ssim_3dgs(a, b) -> jax.Array:
  """Mean of `ssim_map_3dgs` (what 3DGS's `ssim(img1, img2)` returns)."""
  return jnp.mean(ssim_map_3dgs(a, b))


def l1_dssim(render, target, *, ssim_weight: float) -> jax.Array:
  """(1 - w) L1 + w (1 - SSIM), the loss 3DGS trains with (w = 0.2 there)."""
  w = ssim_weight
  return (1.0 - w) * l1(render, target) + w * (1.0 - ssim_3dgs(render, target))


LOSSES: dict[str, Callable] = backends.registered("loss")
LOSSES.setdefault("l1", lambda settings: l1)
LOSSES.setdefault("l1_dssim", lambda settings: lambda r, t: l1_dssim(
    r, t, ssim_weight=float(settings.ssim_weight)))


def register_loss(name: str, factory: Callable, *, overwrite: bool = False) -> Callable:
  """`backends.register("loss", name, factory)`: `factory(settings) -> LossFn` (module
  docstring); an existing name only with `overwrite=True`."""
  return backends.register("loss", name, factory, overwrite=overwrite)


def check_loss_name(name: str) -> None:
  """An unknown `optimise.loss` is a UserError listing the known ones."""
  if name not in LOSSES:
    raise UserError(f"unknown optimise.loss {name!r}; choose one of {sorted(LOSSES)} or "
                    "add one with fd_jax.completion.losses.register_loss")


def make_loss(settings) -> LossFn:
  """The loss function named by `settings.loss`, built from `settings`."""
  check_loss_name(settings.loss)
  return LOSSES[settings.loss](settings)
