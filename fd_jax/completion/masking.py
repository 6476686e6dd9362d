"""Coverage masks of a rendered partial scene.

  alpha [H, W] accumulated opacity of a render (see `fd_jax.rasterize`).
  Masks are bool [H, W]; M = True where the scene OBSERVES the pixel, so the hole to
  inpaint is ~M. Unlike the published code (any non-zero 8-bit channel counts as
  observed), observation is a threshold on alpha, and the hole may be dilated so
  half-covered seam pixels get inpainted too.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["coverage_mask", "dilate", "hole_mask"]


def coverage_mask(alpha: jax.Array, *, threshold: float) -> jax.Array:
  """Observed pixels: alpha > threshold."""
  return alpha > threshold


def dilate(mask: jax.Array, *, pixels: int) -> jax.Array:
  """Binary dilation of a bool [H, W] mask with a (2p+1)^2 square."""
  if pixels <= 0:
    return mask
  size = 2 * pixels + 1
  grown = jax.lax.reduce_window(mask.astype(jnp.float32), 0.0, jax.lax.max, (size, size),
                                (1, 1), "SAME")
  return grown > 0


def hole_mask(alpha: jax.Array, *, threshold: float, dilate_px: int) -> jax.Array:
  """Pixels to inpaint: not observed, grown by `dilate_px`."""
  return dilate(~coverage_mask(alpha, threshold=threshold), pixels=dilate_px)
