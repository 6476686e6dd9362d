"""Multi-view consistency of one method's evaluation views: the `consistency` of a record.

A method's views are its images at its evaluation cameras, in path order (the yaw
protocol: ascending angle), each with a key (`layout.angle_key`: '-30', '+10'). The pairs
are consecutive views, keyed 'A/B' ('-30/-20', '-10/+10'). Per pair (A, B):

  * reprojection: A warped into B (`fd_jax.evaluation.consistency`), PSNR of B against it
    over the pixels both show and I0 did not (`unseen` of B: R0's hole there, the mask
    psnr_hole uses), eroded by `erode_px`. A 3D method's views carry their rendered depth
    (normalised by alpha) and go through it (`reprojection_consistency`, occlusion test
    `rel_tol`); a 2D method (`homography_for_rotations`) goes through the exact homography
    when A and B share a centre (`rotation_consistency`), else through the depth it is
    given (I0's depth carried to the view, `depth_warp.fill_hole_depth` in its hole).
  * flow_epe: WorldScore's forward-backward DIS flow end-point error (px) between A and B,
    `border_px` cropped (`path_flow_consistency`), and its mean over the pairs.

  record["consistency"] = {"pairs": ["-30/-20", ...],
                           "reprojection": {pair: {"psnr": dB or None, "pixels": int}},
                           "flow_epe": {pair: px, ..., "mean": px}}
Images float32 [H, W, 3] in [0, 1]; depths float32 [H, W] camera z in metres; unseen
masks bool [H, W]; cameras `fd_jax.Camera`. Host-side numpy (and OpenCV) throughout.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from fd_jax.errors import UserError
from fd_jax.evaluation import consistency
from fd_jax.splatting import camera as camera_lib

__all__ = ["ConsistencySettings", "settings_from_config", "pair_key", "same_centre",
           "view_consistency"]


class ConsistencySettings(NamedTuple):
  """The plain values of the evaluation config's `consistency` section."""
  erode_px: int
  rel_tol: float
  border_px: int
  dis_preset: str


def settings_from_config(cfg, *,
                         frame_size: tuple[int, int] | None) -> ConsistencySettings | None:
  """`config.consistency` as settings (None when not `enabled`), checked against the
  evaluation's frame size (width, height; None: a shard without scenes, not checked);
  raises UserError naming a bad field."""
  if not cfg.enabled:
    return None
  s = ConsistencySettings(int(cfg.erode_px), float(cfg.rel_tol), int(cfg.border_px),
                          str(cfg.dis_preset))
  if s.erode_px < 0:
    raise UserError(f"consistency.erode_px={s.erode_px} must be >= 0 (pixels)")
  if not s.rel_tol >= 0:
    raise UserError(f"consistency.rel_tol={s.rel_tol} must be >= 0 (relative depth)")
  if s.dis_preset not in consistency.DIS_PRESETS:
    raise UserError(f"unknown consistency.dis_preset {s.dis_preset!r}; use one of "
                    f"{', '.join(consistency.DIS_PRESETS)}")
  w, h = frame_size or (np.inf, np.inf)
  if s.border_px < 0 or 2 * s.border_px >= min(w, h):
    raise UserError(f"consistency.border_px={s.border_px} leaves nothing of the {w}x{h} "
                    "evaluation frames; use a border below half the smaller side")
  return s


def pair_key(key_a: str, key_b: str) -> str:
  """'-10/+10': the record and table key of the pair of views keyed `key_a`, `key_b`."""
  return f"{key_a}/{key_b}"


def same_centre(cam_a: camera_lib.Camera, cam_b: camera_lib.Camera) -> bool:
  """Whether two cameras share a centre (a pure rotation between them; 1 um tolerance as
  `reproject.rotation_homography`)."""
  centre = lambda c: (-np.asarray(c.viewmat, np.float64)[:3, :3].T
                      @ np.asarray(c.viewmat, np.float64)[:3, 3])
  return bool(np.allclose(centre(cam_a), centre(cam_b), atol=1e-6))


def view_consistency(keys: Sequence[str], images, cameras, unseen, *, depths=None,
                     homography_for_rotations: bool,
                     settings: ConsistencySettings) -> dict | None:
  """The record's `consistency` of views in path order (module docstring).

  Args:
    keys: a key per view; images [H, W, 3]; cameras; unseen [H, W] bool per view.
    depths: a depth [H, W] per view, or None when every pair is a rotation of a 2D method.
    homography_for_rotations: a 2D method (the exact homography where the centres agree).
  Returns None for fewer than two views.
  """
  n = len(keys)
  if not len(images) == len(cameras) == len(unseen) == n:
    raise ValueError(f"{n} keys but {len(images)} images, {len(cameras)} cameras and "
                     f"{len(unseen)} unseen masks")
  if n < 2:
    return None
  pairs = [pair_key(keys[i], keys[i + 1]) for i in range(n - 1)]
  reprojection = {}
  for i, name in enumerate(pairs):
    a, b = i, i + 1
    if homography_for_rotations and same_centre(cameras[a], cameras[b]):
      got = consistency.rotation_consistency(images[a], cameras[a], images[b], cameras[b],
                                             unseen[b], erode_px=settings.erode_px)
    else:
      if depths is None:
        raise ValueError(f"pair {name} is not a pure rotation: its views need depths")
      got = consistency.reprojection_consistency(
          images[a], depths[a], cameras[a], images[b], depths[b], cameras[b], unseen[b],
          rel_tol=settings.rel_tol, erode_px=settings.erode_px)
    reprojection[name] = {"psnr": got.psnr, "pixels": got.count}
  flow = consistency.path_flow_consistency(list(images), dis_preset=settings.dis_preset,
                                           border_px=settings.border_px)
  flow_epe = {name: float(e) for name, e in zip(pairs, flow.epe)}
  flow_epe["mean"] = float(flow.mean)
  return {"pairs": pairs, "reprojection": reprojection, "flow_epe": flow_epe}
