"""Cameras for the room: the default input view and level cameras aimed by yaw and pitch.

World axes as in `room` (metres, x right, y DOWN, z forward). The cameras are
`fd_jax.splatting.camera.Camera`s: `viewmat [4,4]` world-to-camera, intrinsics in pixels,
pixel (u, v) centred at (u + 0.5, v + 0.5); angles in degrees.
"""

from __future__ import annotations

import math

import numpy as np

from fd_jax.splatting import camera as camera_lib

# Default input view: near the front wall, 2.1 m above the floor, pitched 10 degrees down.
DEFAULT_CAMERA_POSITION = (0.0, -2.1, 0.5)
DEFAULT_CAMERA_PITCH_DEG = 10.0


def look_camera(position, yaw_deg: float = 0.0, pitch_deg: float = 0.0, *, width: int = 256,
                height: int = 144, hfov_deg: float = 70.0):
  """A level pinhole camera at `position` (world, metres) turned by yaw then pitched down.

  yaw 0 looks along +z, positive yaw turns toward +x; positive pitch looks down (+y).
  """
  yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
  fwd = np.array([math.sin(yaw) * math.cos(pitch), math.sin(pitch),
                  math.cos(yaw) * math.cos(pitch)])
  right = np.array([math.cos(yaw), 0.0, -math.sin(yaw)])
  down = np.cross(fwd, right)
  r = np.stack([right, down, fwd])
  c = np.asarray(position, np.float64)
  viewmat = np.eye(4)
  viewmat[:3, :3] = r
  viewmat[:3, 3] = -r @ c
  f = camera_lib.fx_from_hfov(hfov_deg, width)
  return camera_lib.make_camera(fx=f, fy=f, cx=width / 2.0, cy=height / 2.0, width=width,
                                height=height, viewmat=viewmat.astype(np.float32))


def default_camera(width: int = 256, height: int = 144, hfov_deg: float = 70.0):
  """The input-view camera: near the front wall, 2.1 m up, looking at the back wall.

  It sits at `DEFAULT_CAMERA_POSITION`, faces +z and is pitched down by
  `DEFAULT_CAMERA_PITCH_DEG`; square pixels, principal point at the image centre.
  """
  return look_camera(DEFAULT_CAMERA_POSITION, 0.0, DEFAULT_CAMERA_PITCH_DEG, width=width,
                     height=height, hfov_deg=hfov_deg)
