"""Front-to-back compositing of the binned tiles and its custom VJP.

Symbols (N Gaussians, T tiles of P = S * S pixels, C the per-tile capacity):
  table [N + 1, NUM_ATTRS] per-Gaussian rows (`projection.attribute_table`: mx, my,
  conic a b c, opacity, r g b, z; row N an empty slot), gauss_idx [C, T] int32 each
  tile's depth-sorted list (`binning.bin_gaussians`; N past its end), loads [T] int32
  the list lengths, pix [T, P, 2] pixel centres (x, y) (`pixel_grid`, row-major tiles
  and pixels, centres at +0.5).

`composite(table, gauss_idx, pix, loads)` -> acc_rgb [T,P,3] premultiplied colour,
acc_z [T,P] sum a_i T_i z_i (expected depth, not normalised), t_final [T,P] final
transmittance. All tiles advance in lock step, one Gaussian slot per loop step and
`UNROLL` slots per `while_loop` iteration, with the 3DGS rules: skip q < 0 or
alpha < 1/255, alpha = min(0.99, o exp(-q)), stop before the Gaussian that makes
T (1 - alpha) <= 1e-4. The loop ends after the longest tile list or once every pixel
has stopped. The custom VJP (`composite_fwd`, `composite_bwd`, `backward_loop`) replays
the same loop forward (no division by 1 - alpha) with suffix sums obtained from the
forward totals, so memory is O(pixels + Gaussians + intersections), never
O(pixels x Gaussians); the table's gradient is [N + 1, NUM_ATTRS].

On the CPU both directions run as the native kernels (`fd_jax.splatting.native.forward`
/ `backward`), as `native.backend()` says when traced; elsewhere, or with
FD_JAX_KERNELS=xla, the XLA loops here (`forward_loop`, `backward_loop`) run. Both
compute the same.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from fd_jax.splatting import native
from fd_jax.splatting.projection import ALPHA_MIN, NUM_ATTRS

__all__ = ["composite", "composite_fwd", "composite_bwd", "forward_loop", "backward_loop",
           "pixel_grid", "ALPHA_MAX", "T_MIN", "UNROLL"]

ALPHA_MAX = 0.99  # Per-Gaussian opacity clamp.
T_MIN = 1e-4  # Stop before the Gaussian that makes transmittance <= T_MIN.
UNROLL = 4  # Gaussian slots composited per loop iteration; tile capacities are multiples.


def pixel_grid(ntx: int, nty: int, tile_size: int, dtype):
  """Pixel centres [T, P, 2] (x, y) of every tile, row-major tiles and pixels."""
  ty, tx = np.meshgrid(np.arange(nty), np.arange(ntx), indexing="ij")
  py, px = np.meshgrid(np.arange(tile_size), np.arange(tile_size), indexing="ij")
  gx = tx.reshape(-1, 1) * tile_size + px.reshape(1, -1) + 0.5
  gy = ty.reshape(-1, 1) * tile_size + py.reshape(1, -1) + 0.5
  return jnp.asarray(np.stack([gx, gy], -1), dtype)


def _alpha_terms(attr, pix):
  """Per (tile, pixel) quantities of one loop step; attr [T, 10], pix [T, P, 2]."""
  dx = pix[..., 0] - attr[:, 0:1]
  dy = pix[..., 1] - attr[:, 1:2]
  ca, cb, cc = attr[:, 2:3], attr[:, 3:4], attr[:, 4:5]
  q = 0.5 * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
  gauss = jnp.exp(-q)
  raw = attr[:, 5:6] * gauss
  alpha = jnp.minimum(raw, ALPHA_MAX)
  contributes = (q >= 0) & (alpha >= ALPHA_MIN)
  return dx, dy, gauss, raw, alpha, contributes


def _blend(alpha, contributes, trans, done):
  """The 3DGS stopping rule for one slot: (used, stopped, next T, weight a T) [T, P]."""
  contributes &= ~done
  next_t = trans * (1.0 - alpha)
  stop = contributes & (next_t <= T_MIN)
  use = contributes & ~stop
  w = jnp.where(use, alpha * trans, 0.0)
  return use, stop, next_t, w


def _forward_step(attr, pix, state):
  """Composites one Gaussian slot (attr [T, 10]) into the running state."""
  trans, acc_rgb, acc_z, done = state
  _, _, _, _, alpha, contributes = _alpha_terms(attr, pix)
  use, stop, next_t, w = _blend(alpha, contributes, trans, done)
  acc_rgb = acc_rgb + w[..., None] * attr[:, None, 6:9]
  acc_z = acc_z + w * attr[:, 9:10]
  trans = jnp.where(use, next_t, trans)
  return trans, acc_rgb, acc_z, done | stop


def _slot_block(table, gauss_idx, k, attrs=None):
  """The attributes [UNROLL, T, 10] of slots k .. k + UNROLL - 1 of every tile.

  A render gathers them per loop step (slots past the point where the loop stops are
  never read, and no [C, T, 10] copy is written: a 1200x680 render of 1.6 M Gaussians
  ~30 % faster). Under differentiation both loops read one [C, T, 10] gather, `attrs`,
  made once (measured ~10 % faster forward + backward than gathering twice per slot).
  """
  if attrs is not None:
    return jax.lax.dynamic_slice_in_dim(attrs, k, UNROLL, 0)
  return table[jax.lax.dynamic_slice_in_dim(gauss_idx, k, UNROLL, 0)]


def forward_loop(table, gauss_idx, pix, loads, attrs=None):
  """Front-to-back compositing; returns acc_rgb [T,P,3], acc_z [T,P], t_final [T,P].

  Each loop iteration handles UNROLL consecutive slots so XLA fuses them into one
  pass over the per-pixel state (the capacity is a multiple of UNROLL).
  """
  n_tiles, n_pix = pix.shape[:2]
  dtype = table.dtype
  steps = jnp.max(loads)

  def cond(state):
    k, _, _, _, done = state
    return (k < steps) & ~jnp.all(done)

  def body(state):
    k, *carry = state
    block = _slot_block(table, gauss_idx, k, attrs)
    for u in range(UNROLL):
      carry = _forward_step(block[u], pix, carry)
    return (k + UNROLL, *carry)

  init = (jnp.int32(0), jnp.ones((n_tiles, n_pix), dtype),
          jnp.zeros((n_tiles, n_pix, 3), dtype), jnp.zeros((n_tiles, n_pix), dtype),
          jnp.zeros((n_tiles, n_pix), bool))
  _, trans, acc_rgb, acc_z, _ = jax.lax.while_loop(cond, body, init)
  return acc_rgb, acc_z, trans


@jax.custom_vjp
def composite(table, gauss_idx, pix, loads):
  """table [N + 1, 10] per-Gaussian attributes (row N: an empty slot, opacity 0),
  gauss_idx [C, T] each tile's sorted list (N past its end), pix [T, P, 2].

  Runs the native kernels (`native`, XLA:CPU custom calls) or the XLA loops below, as
  `native.backend()` says when traced; both compute the same."""
  if native.backend() == "native":
    return native.forward(table, gauss_idx, pix, loads)
  return forward_loop(table, gauss_idx, pix, loads)


def composite_fwd(table, gauss_idx, pix, loads):
  if native.backend() == "native":
    out = native.forward(table, gauss_idx, pix, loads)
    return out, (table, gauss_idx, None, pix, loads, out)
  attrs = table[gauss_idx]  # [C, T, 10], read by both loops
  out = forward_loop(table, gauss_idx, pix, loads, attrs)
  return out, (table, gauss_idx, attrs, pix, loads, out)


def composite_bwd(res, cotangents):
  table, gauss_idx, attrs, pix, loads, outputs = res
  if attrs is None:  # the native forward ran; its backward sums into the rows itself
    return (native.backward(table, gauss_idx, pix, loads, outputs, cotangents),
            None, None, None)
  grads = backward_loop(table, gauss_idx, attrs, pix, loads, outputs, cotangents)
  # grads [C, T, 10]: one row per slot, summed into the Gaussians the slots hold.
  return jnp.zeros_like(table).at[gauss_idx].add(grads), None, None, None


def backward_loop(table, gauss_idx, attrs, pix, loads, outputs, cotangents):
  """The compositing's VJP as XLA loops: per-slot gradients [C, T, 10] of the table rows
  gauss_idx names (replays the forward; no division by T)."""
  acc_rgb, acc_z, t_final = outputs
  g_rgb, g_z, g_t = cotangents
  n_tiles, n_pix = pix.shape[:2]
  dtype = table.dtype
  steps = jnp.max(loads)
  # L = sum_i w_i s_i + g_t T_final with s_i = g_rgb . c_i + g_z z_i. The suffix
  # sum_{j>i} w_j s_j + g_t T_final equals `total` minus the running prefix.
  total = jnp.sum(g_rgb * acc_rgb, -1) + g_z * acc_z + g_t * t_final

  def cond(state):
    k, _, _, done, _ = state
    return (k < steps) & ~jnp.all(done)

  def step(attr, trans, prefix, done):
    dx, dy, gauss, raw, alpha, contributes = _alpha_terms(attr, pix)
    use, stop, next_t, w = _blend(alpha, contributes, trans, done)
    color = attr[:, None, 6:9]
    s = jnp.sum(g_rgb * color, -1) + g_z * attr[:, 9:10]
    prefix = prefix + w * s
    suffix = total - prefix
    g_alpha = jnp.where(use, trans * s - suffix / (1.0 - alpha), 0.0)
    g_raw = jnp.where(raw < ALPHA_MAX, g_alpha, 0.0)
    g_q = -g_raw * raw
    ca, cb, cc = attr[:, 2:3], attr[:, 3:4], attr[:, 4:5]
    per_pixel = (
        -g_q * (ca * dx + cb * dy),  # d mean x
        -g_q * (cc * dy + cb * dx),  # d mean y
        0.5 * g_q * dx * dx,  # d conic a
        g_q * dx * dy,  # d conic b
        0.5 * g_q * dy * dy,  # d conic c
        g_raw * gauss,  # d opacity
        w * g_rgb[..., 0], w * g_rgb[..., 1], w * g_rgb[..., 2],  # d colour
        w * g_z,  # d depth
    )
    grad_slot = jnp.stack([jnp.sum(v, axis=1) for v in per_pixel], -1)  # [T, 10]
    trans = jnp.where(use, next_t, trans)
    return trans, prefix, done | stop, grad_slot

  def body(state):
    k, trans, prefix, done, grads = state
    block = _slot_block(table, gauss_idx, k, attrs)
    out = []
    for u in range(UNROLL):
      trans, prefix, done, g = step(block[u], trans, prefix, done)
      out.append(g)
    grads = jax.lax.dynamic_update_slice_in_dim(grads, jnp.stack(out), k, 0)
    return k + UNROLL, trans, prefix, done, grads

  init = (jnp.int32(0), jnp.ones((n_tiles, n_pix), dtype), jnp.zeros((n_tiles, n_pix), dtype),
          jnp.zeros((n_tiles, n_pix), bool),
          jnp.zeros(gauss_idx.shape + (NUM_ATTRS,), dtype))
  return jax.lax.while_loop(cond, body, init)[-1]


composite.defvjp(composite_fwd, composite_bwd)
