"""A GaussianScene as the splats a browser viewer draws (numpy only, no viser import).

  centers      [M, 3] float32  world coordinates (metres), the M valid Gaussians
  covariances  [M, 3, 3] float32  Sigma = R diag(s)^2 R^T, R from the unit wxyz quaternion
  rgbs         [M, 3] float32 in [0, 1]  the view-independent colour: SH_C0 * DC + 0.5,
               clipped (a scene of SH degree > 0 is shown by its DC term only)
  opacities    [M, 1] float32 in [0, 1]  sigmoid of the logit
This is the one place where fd_jax's unconstrained parameters (log scales, opacity
logits, SH, wxyz quaternions) become the activated values viser's splat renderer takes.
"""

from __future__ import annotations

import os

import numpy as np

from fd_jax.errors import UserError
from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import ply

__all__ = ["to_viser", "load_npz", "load_scene", "first", "SCENE_KEYS"]

SCENE_KEYS = ("means", "quats", "log_scales", "opacity_logits", "sh", "valid")


def to_viser(scene: gs.GaussianScene):
  """(centers, covariances, rgbs, opacities) of the valid Gaussians (see module doc)."""
  valid = gs.compact(scene)
  means, quats, scales, opacities, sh = (np.asarray(a, np.float32)
                                         for a in gs.activated(valid))
  rot = np.asarray(gs.quat_to_rotmat(quats), np.float32)
  covariances = np.einsum("nij,nj,nkj->nik", rot, scales * scales, rot)
  rgbs = np.clip(np.asarray(gs.sh_dc_to_rgb(sh[:, 0]), np.float32), 0.0, 1.0)
  return (means.astype(np.float32), covariances.astype(np.float32), rgbs,
          opacities.reshape(-1, 1).astype(np.float32))


def load_scene(path: str, count: int | None = None) -> gs.GaussianScene:
  """The scene of a run's file: a `.ply` (`fd_jax.splatting.ply.read_ply`) or an npz
  (`load_npz`); with `count`, its first `count` Gaussians only (cameras.json's
  `scene_count`: a step's scene within the final one)."""
  if path.endswith(".ply"):
    if not os.path.isfile(path):
      raise UserError(f"scene file {path} is missing")
    try:
      scene = ply.read_ply(path)
    except (ValueError, OSError) as e:
      raise UserError(f"{path} is not a 3DGS PLY file: {e}") from None
  else:
    scene = load_npz(path)
  return scene if count is None else first(scene, count, where=path)


def first(scene: gs.GaussianScene, count: int, *, where: str = "scene") -> gs.GaussianScene:
  """The first `count` valid Gaussians of `scene` (in slot order), compacted."""
  keep = np.flatnonzero(np.asarray(scene.valid))
  if count > len(keep):
    raise UserError(f"{where} holds {len(keep)} Gaussians, fewer than the "
                    f"{count} a step of the run had; the run's files do not match")
  keep = keep[:count]
  return gs.make_scene(**{k: np.asarray(getattr(scene, k))[keep] for k in SCENE_KEYS},
                       sh_degree=scene.sh_degree)


def load_npz(path: str) -> gs.GaussianScene:
  """The GaussianScene of a run's scene.npz / scenes/*.npz (keys: SCENE_KEYS, sh_degree)."""
  if not os.path.isfile(path):
    raise UserError(f"scene file {path} is missing")
  try:
    with np.load(path) as z:
      arrays = {k: z[k] for k in SCENE_KEYS}
      degree = int(z["sh_degree"])
  except (KeyError, ValueError, OSError) as e:
    raise UserError(f"{path} is not a fd_jax scene (.npz with {', '.join(SCENE_KEYS)}, "
                    f"sh_degree): {e}") from None
  try:
    return gs.make_scene(**arrays, sh_degree=degree)
  except ValueError as e:
    raise UserError(f"{path}: {e}") from None
