"""Gaussian scenes as pytrees of unconstrained parameters.

Symbols and shapes (N Gaussians, K = (degree + 1)^2 SH coefficients per channel):
  means          [N, 3] float32, world coordinates (metres).
  quats          [N, 4] float32, rotation quaternion (w, x, y, z); any norm, normalised
                 when activated.
  log_scales     [N, 3] float32, log of the per-axis standard deviations (metres).
  opacity_logits [N]    float32, logit of the opacity.
  sh             [N, K, 3] float32, real SH coefficients; sh[:, 0] is the DC term, so the
                 colour of a degree-0 scene is SH_C0 * sh[:, 0] + 0.5 (3DGS convention).
  valid          [N]    bool, False for padding slots; invalid Gaussians render nothing.
  sh_degree      static int.

A scene has a fixed capacity N inside jit (padding slots have valid = False), so
growing it within the capacity never retraces; `compact` and `grow` run on the host.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "SH_C0",
    "GaussianScene",
    "num_sh_coeffs",
    "rgb_to_sh_dc",
    "sh_dc_to_rgb",
    "make_scene",
    "empty_scene",
    "activated",
    "concatenate",
    "compact",
    "grow",
    "append_into_capacity",
    "num_valid",
    "normalize_quats",
    "quat_to_rotmat",
    "rotmat_to_quat",
    "quat_multiply",
]

SH_C0 = 0.28209479177387814


def num_sh_coeffs(degree: int) -> int:
  if not 0 <= degree <= 3:
    raise ValueError(f"SH degree must be in 0..3, got {degree}")
  return (degree + 1) ** 2


def rgb_to_sh_dc(rgb):
  """Colour in [0, 1] -> DC coefficient (inverse of `sh_dc_to_rgb`)."""
  return (rgb - 0.5) / SH_C0


def sh_dc_to_rgb(dc):
  return dc * SH_C0 + 0.5


@dataclasses.dataclass(frozen=True)
class GaussianScene:
  """Unconstrained Gaussian parameters (see module docstring for shapes)."""

  means: jax.Array
  quats: jax.Array
  log_scales: jax.Array
  opacity_logits: jax.Array
  sh: jax.Array
  valid: jax.Array
  sh_degree: int = dataclasses.field(metadata=dict(static=True), default=0)

  @property
  def capacity(self) -> int:
    return self.means.shape[0]

  @property
  def scales(self) -> jax.Array:
    return jnp.exp(self.log_scales)

  @property
  def opacities(self) -> jax.Array:
    """Activated opacity in (0, 1); exactly 0 for invalid slots."""
    return jnp.where(self.valid, jax.nn.sigmoid(self.opacity_logits), 0.0)


jax.tree_util.register_dataclass(GaussianScene)


def _check_shapes(means, quats, log_scales, opacity_logits, sh, valid, sh_degree):
  n = means.shape[0]
  k = num_sh_coeffs(sh_degree)
  expected = {
      "means": (means.shape, (n, 3)),
      "quats": (quats.shape, (n, 4)),
      "log_scales": (log_scales.shape, (n, 3)),
      "opacity_logits": (opacity_logits.shape, (n,)),
      "sh": (sh.shape, (n, k, 3)),
      "valid": (valid.shape, (n,)),
  }
  for name, (got, want) in expected.items():
    if tuple(got) != want:
      raise ValueError(f"GaussianScene.{name} has shape {tuple(got)}, expected {want}")


def make_scene(*, means, quats=None, log_scales=None, opacity_logits=None, sh=None,
               valid=None, sh_degree: int = 0, colors=None, scales=None,
               opacities=None) -> GaussianScene:
  """Builds a scene; activated values (`colors`, `scales`, `opacities`) are converted.

  Missing rotations default to identity, missing SH rest coefficients to zero.
  """
  means = jnp.asarray(means, jnp.float32)
  n = means.shape[0]
  k = num_sh_coeffs(sh_degree)
  if quats is None:
    quats = jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0], jnp.float32), (n, 1))
  if log_scales is None:
    log_scales = jnp.log(jnp.asarray(scales, jnp.float32)) if scales is not None else \
        jnp.full((n, 3), np.log(0.01), jnp.float32)
  if opacity_logits is None:
    if opacities is None:
      opacity_logits = jnp.zeros((n,), jnp.float32)
    else:
      o = jnp.clip(jnp.asarray(opacities, jnp.float32), 1e-6, 1 - 1e-6)
      opacity_logits = jnp.log(o) - jnp.log1p(-o)
  if sh is None:
    sh = jnp.zeros((n, k, 3), jnp.float32)
    if colors is not None:
      sh = sh.at[:, 0].set(rgb_to_sh_dc(jnp.asarray(colors, jnp.float32)))
  if valid is None:
    valid = jnp.ones((n,), bool)
  args = [jnp.asarray(a, jnp.float32) for a in (quats, log_scales, opacity_logits, sh)]
  valid = jnp.asarray(valid, bool)
  _check_shapes(means, *args, valid, sh_degree)
  return GaussianScene(means, *args, valid, sh_degree)


def empty_scene(capacity: int, sh_degree: int = 0) -> GaussianScene:
  """A scene of `capacity` invalid slots."""
  return make_scene(means=jnp.zeros((capacity, 3)), valid=jnp.zeros((capacity,), bool),
                    sh_degree=sh_degree)


def activated(scene: GaussianScene):
  """Returns (means, unit quats, scales, opacities, sh) ready for `rasterize`."""
  return (scene.means, normalize_quats(scene.quats), scene.scales, scene.opacities, scene.sh)


def num_valid(scene: GaussianScene) -> int:
  """Host-side count of valid Gaussians."""
  return int(np.asarray(scene.valid).sum())


def _leaves(scene: GaussianScene):
  return (scene.means, scene.quats, scene.log_scales, scene.opacity_logits, scene.sh,
          scene.valid)


def concatenate(scenes: Sequence[GaussianScene]) -> GaussianScene:
  """Concatenates scenes along N (all slots kept, valid or not)."""
  if not scenes:
    raise ValueError("concatenate needs at least one scene")
  degrees = {s.sh_degree for s in scenes}
  if len(degrees) != 1:
    raise ValueError(f"cannot concatenate scenes of SH degrees {sorted(degrees)}")
  parts = zip(*(_leaves(s) for s in scenes))
  return GaussianScene(*(jnp.concatenate(p, axis=0) for p in parts), scenes[0].sh_degree)


def compact(scene: GaussianScene, capacity: int | None = None) -> GaussianScene:
  """Host-side: moves valid Gaussians to the front, drops or adds padding to `capacity`.

  With `capacity=None` the result holds exactly the valid Gaussians. Order of the
  valid Gaussians is preserved.
  """
  keep = np.flatnonzero(np.asarray(scene.valid))
  capacity = len(keep) if capacity is None else int(capacity)
  if capacity < len(keep):
    raise ValueError(f"capacity {capacity} < {len(keep)} valid Gaussians")
  out = []
  for leaf in _leaves(scene):
    leaf = np.asarray(leaf)[keep]
    padded = np.zeros((capacity,) + leaf.shape[1:], leaf.dtype)
    padded[: len(keep)] = leaf
    out.append(jnp.asarray(padded))
  return GaussianScene(*out, scene.sh_degree)


def grow(scene: GaussianScene, capacity: int) -> GaussianScene:
  """Host-side: pads the scene with invalid slots up to `capacity` (no reordering)."""
  n = scene.capacity
  if capacity < n:
    raise ValueError(f"grow: capacity {capacity} < current {n}")
  return concatenate([scene, empty_scene(capacity - n, scene.sh_degree)])


def append_into_capacity(scene: GaussianScene, new: GaussianScene) -> GaussianScene:
  """Writes the valid Gaussians of `new` into free slots of `scene` (jit-compatible).

  Shapes never change, so a jitted caller does not retrace. Valid Gaussians of
  `new` that do not fit are dropped; check `num_valid` on the host (or call `grow`
  first) when that matters.
  """
  if new.sh_degree != scene.sh_degree:
    raise ValueError(f"SH degree mismatch: {scene.sh_degree} vs {new.sh_degree}")
  cap, n_new = scene.capacity, new.capacity
  m = min(cap, n_new)
  # The j-th valid new Gaussian goes into the j-th free slot; index `cap` means "none".
  free_slots = jnp.nonzero(~scene.valid, size=cap, fill_value=cap)[0][:m]
  sources = jnp.nonzero(new.valid, size=n_new, fill_value=n_new)[0][:m]
  dest = jnp.where(sources < n_new, free_slots, cap)
  src = jnp.minimum(sources, n_new - 1)
  out = [old.at[dest].set(fresh[src], mode="drop")
         for old, fresh in zip(_leaves(scene), _leaves(new))]
  return GaussianScene(*out, scene.sh_degree)


@jax.jit
def normalize_quats(quats: jax.Array) -> jax.Array:
  """Unit quaternions; a zero quaternion becomes the identity (finite gradients).

  Jitted, as the other small functions the eager paths call (projection, tile ranges,
  the geometric predictor): one compiled program per shape instead of one per op.
  """
  norm2 = jnp.sum(quats * quats, axis=-1, keepdims=True)
  safe = norm2 > 1e-24
  q = jnp.where(safe, quats, jnp.array([1.0, 0.0, 0.0, 0.0], quats.dtype))
  return q * jax.lax.rsqrt(jnp.where(safe, norm2, 1.0))


def quat_to_rotmat(quats: jax.Array) -> jax.Array:
  """Unit quaternions (w, x, y, z) [..., 4] -> rotation matrices [..., 3, 3]."""
  w, x, y, z = jnp.moveaxis(quats, -1, 0)
  return jnp.stack([
      jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
      jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
      jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
  ], -2)


def quat_multiply(a: jax.Array, b: jax.Array) -> jax.Array:
  """Hamilton product a * b of (w, x, y, z) quaternions; rotation b first, then a."""
  aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
  bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
  return jnp.stack([
      aw * bw - ax * bx - ay * by - az * bz,
      aw * bx + ax * bw + ay * bz - az * by,
      aw * by - ax * bz + ay * bw + az * bx,
      aw * bz + ax * by - ay * bx + az * bw,
  ], -1)


def rotmat_to_quat(r: jax.Array) -> jax.Array:
  """Rotation matrix [3, 3] -> unit quaternion (w, x, y, z) with w >= 0.

  Shepperd's method, branch chosen by the largest diagonal term for stability.
  """
  r = jnp.asarray(r)
  tr = r[0, 0] + r[1, 1] + r[2, 2]
  cands = jnp.stack([
      jnp.stack([1 + tr, r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]),
      jnp.stack([r[2, 1] - r[1, 2], 1 + r[0, 0] - r[1, 1] - r[2, 2], r[0, 1] + r[1, 0],
                 r[0, 2] + r[2, 0]]),
      jnp.stack([r[0, 2] - r[2, 0], r[0, 1] + r[1, 0], 1 - r[0, 0] + r[1, 1] - r[2, 2],
                 r[1, 2] + r[2, 1]]),
      jnp.stack([r[1, 0] - r[0, 1], r[0, 2] + r[2, 0], r[1, 2] + r[2, 1],
                 1 - r[0, 0] - r[1, 1] + r[2, 2]]),
  ])
  pick = jnp.argmax(jnp.stack([tr, r[0, 0], r[1, 1], r[2, 2]]))
  q = cands[pick]
  q = q / jnp.linalg.norm(q)
  return jnp.where(q[0] < 0, -q, q)
