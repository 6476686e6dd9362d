"""Filtering and merging newly predicted Gaussians into the scene.

  `new` is a camera-space GaussianScene from a predictor for a camera at pose g,
  layer-major and row-major per layer as in `fd_jax.completion.predictor`: N_new =
  layers * (H + 2 b) * (W + 2 b), where b >= 0 is the predictor's `border` (Flash3D's kept
  padding band, px per side; 0 for H x W layouts). `hole` [H, W] bool marks the pixels the
  scene did not observe. Only Gaussians of hole pixels are kept (never those of the band:
  they lie outside the new view, where nothing constrains them), moved to world space
  (means AND rotations: the published code rotates only the means), and written into free
  slots of the fixed-capacity scene.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from fd_jax.splatting import camera as camera_lib
from fd_jax.splatting import gaussians as gs

__all__ = ["keep_pixels", "to_world", "merge", "capacity_for", "with_room"]

CAPACITY_BUCKET = 16384  # Scene capacities are multiples of this.


def keep_pixels(new: gs.GaussianScene, keep: jnp.ndarray, *,
                border: int = 0) -> gs.GaussianScene:
  """Invalidates Gaussians whose pixel is not in `keep [H, W]` (all layers).

  `border`: the predictor's band width (px per side); the band's Gaussians are dropped
  (`keep` is padded with False to (H + 2 border) x (W + 2 border)).
  """
  if border < 0:
    raise ValueError(f"border must be >= 0, got {border}")
  per_pixel = jnp.pad(jnp.asarray(keep, bool), border, constant_values=False).reshape(-1)
  layers = new.capacity // per_pixel.shape[0]
  if layers < 1 or layers * per_pixel.shape[0] != new.capacity:
    h, w = keep.shape
    raise ValueError(f"{new.capacity} Gaussians are not a whole number of layers of "
                     f"{w + 2 * border}x{h + 2 * border} pixels ({w}x{h} keep mask, border "
                     f"{border}); is the predictor's border passed?")
  return dataclasses.replace(new, valid=new.valid & jnp.tile(per_pixel, layers))


def to_world(scene: gs.GaussianScene, camera: camera_lib.Camera) -> gs.GaussianScene:
  """Moves a camera-space scene to world space: x_w = R^T (x_c - t), q_w = q(R^T) * q_c.

  SH band 1 is rotated with the Gaussians: its colour term is C1 v . d with
  v = (-c, -a, b) for the coefficients (a, b, c) of sh[:, 1:4] (fd_jax.splatting.sh's basis), so
  v_w = R^T v. Bands >= 2 are not rotated (no predictor here emits them).
  """
  rot = camera.viewmat[:3, :3]
  t = camera.viewmat[:3, 3]
  means = (scene.means - t) @ rot  # == R^T (x - t) row-wise
  q_c2w = gs.rotmat_to_quat(rot.T)
  quats = gs.quat_multiply(jnp.broadcast_to(q_c2w, scene.quats.shape), scene.quats)
  sh = scene.sh
  if scene.sh_degree >= 1:
    a, b, c = sh[:, 1], sh[:, 2], sh[:, 3]  # each [N, 3] (per colour channel)
    v = jnp.stack([-c, -a, b], 1)  # [N, 3 (xyz), 3 (rgb)]
    v_w = jnp.einsum("ij,njc->nic", rot.T, v)
    sh = sh.at[:, 1].set(-v_w[:, 1]).at[:, 2].set(v_w[:, 2]).at[:, 3].set(-v_w[:, 0])
  return dataclasses.replace(scene, means=means, quats=quats, sh=sh)


def capacity_for(n: int) -> int:
  """The smallest multiple of CAPACITY_BUCKET that holds n Gaussians."""
  return -(-n // CAPACITY_BUCKET) * CAPACITY_BUCKET


def with_room(scene: gs.GaussianScene, extra: int) -> gs.GaussianScene:
  """`scene` with free slots for `extra` more Gaussians: itself when they fit, else
  compacted (on the host) into `capacity_for(valid + extra)` slots, so that jitted
  consumers recompile only when a bucket is crossed. The scene's one growth rule
  (`merge` and `stages.lift`)."""
  need = gs.num_valid(scene) + int(extra)
  return gs.compact(scene, capacity=capacity_for(need)) if need > scene.capacity else scene


def merge(scene: gs.GaussianScene, new_world: gs.GaussianScene) -> gs.GaussianScene:
  """Appends the valid Gaussians of `new_world`, growing the capacity (`with_room`)."""
  return gs.append_into_capacity(with_room(scene, gs.num_valid(new_world)), new_world)
