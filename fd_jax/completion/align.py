"""Robust alignment of a new view's depth to the depth rendered from the scene.

  depth, target [H, W] camera z in metres; weights / mask [H, W] (pixels that count).
  Fits target ~ s * depth (+ b) by iteratively reweighted least squares with Cauchy
  weights on the residuals (scale from the median absolute residual), so that the
  new geometry meets the old where both are observed. The published method does not
  align; this is `config.depth.align`.

  `masked_median` is the residuals' median without a sort: jnp.nanmedian's value, bit
  for bit, by bisection on the float bits (32 counting passes; a 1200x680 frame's sort
  cost ~10x more, and the fit takes one median per iteration).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["masked_median", "fit_scale_shift", "align_depth"]


def _order_statistic(bits, mask, k):
  """The k-th smallest (0-based) of the int32 `bits` where `mask`, all in [0, +inf]."""
  def body(_, lohi):
    lo, hi = lohi
    mid = lo + (hi - lo) // 2
    ok = jnp.sum(mask & (bits <= mid), dtype=jnp.int32) >= k + 1
    return jnp.where(ok, lo, mid + 1), jnp.where(ok, mid, hi)
  inf_bits = jnp.int32(0x7F800000)  # +inf; bits of non-negative floats order as they do
  lo, _ = jax.lax.fori_loop(0, 32, body, (jnp.int32(0), inf_bits))
  return lo


def masked_median(x, mask):
  """`jnp.nanmedian(jnp.where(mask, x, nan))` (the same bits) for x >= 0 (or NaN, which
  does not count, as there) of any shape: the two middle order statistics found by
  bisection on the float bits, combined by nanmedian's linear interpolation."""
  x = x.reshape(-1).astype(jnp.float32)
  mask = mask.reshape(-1) & ~jnp.isnan(x)
  bits = jax.lax.bitcast_convert_type(jnp.where(mask, x, 0.0), jnp.int32)
  n = jnp.sum(mask, dtype=jnp.int32).astype(jnp.float32)
  q = 0.5 * (n - 1.0)
  low, high = jnp.floor(q), jnp.ceil(q)
  high_weight = q - low
  low_weight = 1.0 - high_weight
  value = lambda k: jax.lax.bitcast_convert_type(
      _order_statistic(bits, mask, jnp.maximum(k, 0.0).astype(jnp.int32)), jnp.float32)
  return value(low) * low_weight + value(high) * high_weight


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
    sigma = jnp.maximum(1.4826 * masked_median(big, m > 0), 1e-6)
    w = 1.0 / (1.0 + (r / (2.385 * sigma)) ** 2)  # Cauchy weights
    return solve(w)

  s, b = jax.lax.fori_loop(0, iters, body, solve(jnp.ones_like(x)))
  return jnp.where(enough, s, 1.0), jnp.where(enough, b, 0.0)


def align_depth(depth, target, mask, *, fit_shift: bool, iters: int):
  """`depth` rescaled (and shifted) onto `target` on `mask`; also returns (s, b)."""
  s, b = fit_scale_shift(depth, target, mask, fit_shift=fit_shift, iters=iters)
  return depth * s + b, (s, b)
