"""Where the viewer puts things: frustum size, the first view, the drawn camera path.

Numpy only (no viser import). Inputs:
  centers  [M, 3] float  the final scene's splat centres, world coordinates, metres
  c2ws     [P, 4, 4] float64  the run's cameras in visiting order (I0 first),
           camera-to-world, OpenCV axes (x right, y down, z forward)
The scene's scale `depth` is the median distance of the splat centres from I0's camera
centre (metres; `_EMPTY_SCENE_DEPTH_M` for an empty scene). "Up" is I0's -y axis.

  frustum_scale   the frustums' depth: `FRUSTUM_FRACTION` x depth. A viser frustum of
                  scale s has its apex at the camera centre and its image (the far face)
                  at s along the optical axis, s tan(fov / 2) half-high.
  initial_view    `View(position, look_at, up, fov)`: behind the rearmost camera by
                  `SETBACK_FRACTION` x depth and above the highest by `RAISE_FRACTION` x
                  depth (both along I0's axes), centred between the leftmost and the
                  rightmost camera, looking at the scene's centre (the median of the
                  splat centres along each of I0's axes), with I0's vertical field of view.
  path_segments   [S, 2, 3] line segments through the points just above the top edge
                  of each frustum's image (camera centre + scale (z - (1 +
                  `PATH_LIFT`) tan(fov / 2) y), in the camera's axes), along the path
                  interpolated as the path video does (slerp / lerp,
                  `fd_jax.completion.path_video`), `PATH_SAMPLES_PER_SEGMENT` per pair:
                  a pure-rotation path (every centre at I0's) still shows its order,
                  and the frustums' images do not hide the line.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fd_jax.completion import path_video

__all__ = ["View", "scene_depth", "frustum_scale", "initial_view", "path_segments",
           "FRUSTUM_FRACTION", "SETBACK_FRACTION", "RAISE_FRACTION",
           "PATH_SAMPLES_PER_SEGMENT", "PATH_LIFT"]

# Display choices (not tunable per run; the viewer has no config). At these values, for
# a wall filling I0's view, the frustums of the outward10 yaw fan cover 3% of the first
# view and the wall 40% (tests/viewer_test.py).
FRUSTUM_FRACTION = 0.08
SETBACK_FRACTION = 0.5
RAISE_FRACTION = 0.25
PATH_SAMPLES_PER_SEGMENT = 12
PATH_LIFT = 0.15  # above the image's top edge by this fraction of its half-height
_EMPTY_SCENE_DEPTH_M = 1.0


@dataclasses.dataclass(frozen=True)
class View:
  """A viewer camera: world position [3], the point looked at [3], up [3] (unit), fov
  (vertical, radians)."""
  position: np.ndarray
  look_at: np.ndarray
  up: np.ndarray
  fov: float


def scene_depth(centers, c2w0) -> float:
  """The median distance (metres) of `centers` from the camera centre of `c2w0`."""
  centers = np.asarray(centers, np.float64).reshape(-1, 3)
  if len(centers) == 0:
    return _EMPTY_SCENE_DEPTH_M
  d = float(np.median(np.linalg.norm(centers - np.asarray(c2w0)[:3, 3], axis=-1)))
  return d if d > 0 else _EMPTY_SCENE_DEPTH_M


def frustum_scale(depth: float) -> float:
  return FRUSTUM_FRACTION * float(depth)


def initial_view(c2ws, centers, *, fov: float) -> View:
  """The first view of the run (see the module docstring)."""
  c2ws = np.asarray(c2ws, np.float64).reshape(-1, 4, 4)
  r0, c0 = c2ws[0, :3, :3], c2ws[0, :3, 3]
  depth = scene_depth(centers, c2ws[0])
  local = (c2ws[:, :3, 3] - c0) @ r0  # centres in I0's axes
  x = 0.5 * (local[:, 0].min() + local[:, 0].max())
  y = local[:, 1].min() - RAISE_FRACTION * depth  # -y is up
  z = local[:, 2].min() - SETBACK_FRACTION * depth
  position = c0 + r0 @ np.array([x, y, z])
  centers = np.asarray(centers, np.float64).reshape(-1, 3)
  # The median along I0's axes (a per-axis median depends on the axes chosen).
  look_at = (c0 + r0 @ np.median((centers - c0) @ r0, axis=0) if len(centers)
             else c0 + depth * r0[:, 2])  # empty: straight ahead of I0
  return View(position, look_at, -r0[:, 1].copy(), float(fov))


def path_segments(c2ws, scale: float, *, fov: float) -> np.ndarray:
  """[S, 2, 3] segments of the drawn path (see the module docstring; `fov` vertical,
  radians); S = 0 for one camera."""
  c2ws = [np.asarray(m, np.float64) for m in c2ws]
  if len(c2ws) < 2:
    return np.zeros((0, 2, 3))
  frames = path_video.interpolate_path(c2ws, PATH_SAMPLES_PER_SEGMENT)
  local = scale * np.array([0.0, -(1.0 + PATH_LIFT) * np.tan(0.5 * fov), 1.0])
  points = np.array([m[:3, 3] + m[:3, :3] @ local for m in frames])
  return np.stack([points[:-1], points[1:]], axis=1)
