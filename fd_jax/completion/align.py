"""Robust alignment of a new view's depth to the depth rendered from the scene.

  depth, target [H, W] camera z in metres; weights / mask [H, W] (pixels that count).
  Fits target ~ s * depth (+ b) by iteratively reweighted least squares with Cauchy
  weights on the residuals (scale from the median absolute residual), so that the
  new geometry meets the old where both are observed. The published method does not
  align; this is `config.depth.align`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["fit_scale_shift", "align_depth"]


def fit_scale_shift(depth, target, mask, *, fit_shift: bool, iters: int):
  """Returns (scale, shift) minimising a Cauchy-robust |s * depth + b - target|.

  With `fit_shift=False` b is 0. Too few observed pixels (< 16) give (1, 0).
  """
  x = depth.reshape(-1)
  y = target.reshape(-1)
  m = (mask.reshape(-1) & jnp.isfinite(x) & jnp.isfinite(y) & (x > 0) & (y > 0))
  m = m.astype(x.dtype)
  enough = jnp.sum(m) >= 16

  def solve(w):
    w = w * m
    if fit_shift:
      sw, sx, sy = jnp.sum(w), jnp.sum(w * x), jnp.sum(w * y)
      sxx, sxy = jnp.sum(w * x * x), jnp.sum(w * x * y)
      det = sw * sxx - sx * sx
      ok = jnp.abs(det) > 1e-12 * (sw * sxx + 1e-30)
      s = jnp.where(ok, (sw * sxy - sx * sy) / jnp.where(ok, det, 1.0), 1.0)
      b = jnp.where(ok, (sy - s * sx) / jnp.maximum(sw, 1e-12), 0.0)
      return s, b
    s = jnp.sum(w * x * y) / jnp.maximum(jnp.sum(w * x * x), 1e-12)
    return s, jnp.zeros_like(s)

  def body(_, sb):
    s, b = sb
    r = jnp.abs(s * x + b - y)
    big = jnp.where(m > 0, r, jnp.inf)
    sigma = jnp.maximum(1.4826 * jnp.nanmedian(jnp.where(m > 0, big, jnp.nan)), 1e-6)
    w = 1.0 / (1.0 + (r / (2.385 * sigma)) ** 2)  # Cauchy weights
    return solve(w)

  s, b = jax.lax.fori_loop(0, iters, body, solve(jnp.ones_like(x)))
  return jnp.where(enough, s, 1.0), jnp.where(enough, b, 0.0)


def align_depth(depth, target, mask, *, fit_shift: bool, iters: int):
  """`depth` rescaled (and shifted) onto `target` on `mask`; also returns (s, b)."""
  s, b = fit_scale_shift(depth, target, mask, fit_shift=fit_shift, iters=iters)
  return depth * s + b, (s, b)
