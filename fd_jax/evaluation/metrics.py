"""Image metrics: PSNR (optionally masked) and SSIM.

  Images float [H, W, 3] in [0, 1]; masks bool [H, W] (pixels that count).
  SSIM: Gaussian window (11 taps, sigma 1.5), K1 = 0.01, K2 = 0.03, data range 1,
  'valid' filtering as in the original SSIM paper, channels averaged.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["psnr", "ssim", "ssim_map"]


def psnr(a, b, mask=None) -> jax.Array:
  """10 log10(1 / MSE) over the (masked) pixels; NaN for an empty mask."""
  err = (jnp.asarray(a, jnp.float32) - jnp.asarray(b, jnp.float32)) ** 2
  if mask is None:
    mse = jnp.mean(err)
  else:
    m = jnp.asarray(mask, jnp.float32)[..., None]
    count = jnp.sum(m) * err.shape[-1]
    mse = jnp.where(count > 0, jnp.sum(err * m) / jnp.maximum(count, 1.0), jnp.nan)
  return -10.0 * jnp.log10(jnp.maximum(mse, 1e-12))


def _gaussian_window(size: int = 11, sigma: float = 1.5):
  x = np.arange(size) - (size - 1) / 2
  g = np.exp(-0.5 * (x / sigma) ** 2)
  return jnp.asarray(g / g.sum(), jnp.float32)


def _filter(x, w):
  """Separable 'valid' filter of [H, W, C] with the 1-D window w."""
  k = w.shape[0]
  x = jnp.moveaxis(x, -1, 0)[:, None]  # [C, 1, H, W]
  x = jax.lax.conv_general_dilated(x, w.reshape(1, 1, k, 1), (1, 1), "VALID")
  x = jax.lax.conv_general_dilated(x, w.reshape(1, 1, 1, k), (1, 1), "VALID")
  return jnp.moveaxis(x[:, 0], 0, -1)


def ssim_map(a, b, *, k1: float = 0.01, k2: float = 0.03):
  """Per-pixel SSIM [H-10, W-10, C] (valid region)."""
  a = jnp.asarray(a, jnp.float32)
  b = jnp.asarray(b, jnp.float32)
  w = _gaussian_window()
  mu_a, mu_b = _filter(a, w), _filter(b, w)
  saa = _filter(a * a, w) - mu_a ** 2
  sbb = _filter(b * b, w) - mu_b ** 2
  sab = _filter(a * b, w) - mu_a * mu_b
  c1, c2 = k1 ** 2, k2 ** 2
  return ((2 * mu_a * mu_b + c1) * (2 * sab + c2)) / ((mu_a ** 2 + mu_b ** 2 + c1) *
                                                       (saa + sbb + c2))


def ssim(a, b, mask=None) -> jax.Array:
  """Mean SSIM (11x11 Gaussian window, sigma 1.5, the standard constants).

  With `mask [H, W]` bool, the mean is over the windows lying wholly inside the mask
  (NaN when there is none).
  """
  m = ssim_map(a, b)
  if mask is None:
    return jnp.mean(m)
  k = _gaussian_window().shape[0]
  inside = jnp.asarray(mask, jnp.float32)[..., None]
  box = jnp.ones((k,), jnp.float32)
  whole = _filter(inside, box)[..., 0] >= k * k - 0.5  # every pixel of the window in mask
  count = jnp.sum(whole)
  return jnp.where(count > 0, jnp.sum(jnp.mean(m, -1) * whole) / jnp.maximum(count, 1), jnp.nan)
