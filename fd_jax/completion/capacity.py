"""Capacity bounds of a run: how many Gaussians the schedule can add, known before the
first pose, so the scene's capacity is fixed for the run and every stage compiles once.

  `initial_observed` {Pose: bool [H, W]} is R0's coverage at each pose (alpha over
  `mask.alpha_threshold`); poses are `fd_jax.completion.schedule.Pose`, cameras
  `fd_jax.Camera` (cam0 = I0's, at the world origin). Counts are Gaussians (or, for
  `hole_bound`, pixels / lifted blocks).
"""

from __future__ import annotations

import numpy as np

from fd_jax.completion import masking
from fd_jax.completion import reproject
from fd_jax.splatting import gaussians as gs

__all__ = ["hole_bound", "scene_bound"]


def hole_bound(config, cam0, poses, initial_observed) -> list[int]:
  """Upper bounds of the pixels (or, lifted in d x d blocks, the blocks) each pose of the
  schedule will lift.

  R0's hole at a pose bounds it, but counts again what earlier poses fill. For a pose
  that is a pure rotation, only rays no earlier frame saw (I0 or an earlier pure-rotation
  pose, whose lifted pixels cover their whole view) can be holes: that count, grown by
  the mask dilation plus 2 px for partially covered seams, and by a quarter, is used
  when smaller. A d x d block holding a hole pixel lies within d - 1 px of it, so the
  blocks are at most the hole grown by d - 1 px, over d^2. A bound that is too small is
  never wrong, only slower: `stages.lift` grows the scene (and the stages compile again)
  when the new Gaussians do not fit.
  """
  d = int(config.predictor.new_view_downsample)
  seen, out = [cam0], []
  for pose in poses:
    cam = pose.camera(cam0)
    hole = np.asarray(masking.dilate(~initial_observed[pose], pixels=d - 1))
    count = int(hole.sum())
    if pose.is_pure_rotation:
      unseen = reproject.unseen_by(seen, cam)
      grown = masking.dilate(unseen, pixels=int(config.mask.dilate_px) + 2 + d - 1)
      count = min(count, int(1.25 * np.asarray(grown).sum()))
      seen.append(cam)
    out.append(-(-count // (d * d)))
  return out


def scene_bound(config, cam0, poses, scene0: gs.GaussianScene, initial_observed, *,
                border: int) -> int:
  """The Gaussians the scene can hold at the end of the schedule: R0's valid ones plus,
  per bounded hole pixel (`hole_bound`), as many as R0 has per pixel. R0 keeps a
  predictor's `border` band: layers x (H + 2 border) x (W + 2 border) Gaussians."""
  b = int(border)
  per_pixel = scene0.capacity // ((cam0.width + 2 * b) * (cam0.height + 2 * b))
  return gs.num_valid(scene0) + per_pixel * sum(hole_bound(config, cam0, poses,
                                                           initial_observed))
