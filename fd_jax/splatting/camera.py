"""Pinhole cameras: intrinsics, world-to-camera poses, and their updates.

Conventions (fixed for the whole project):
  * OpenCV camera axes: x right, y down, z forward (into the scene).
  * `viewmat` is the 4x4 world-to-camera matrix: x_cam = R @ x_world + t.
  * Intrinsics in pixels; pixel (u, v) has its centre at (u + 0.5, v + 0.5), so a
    point projects to (fx * x / z + cx, fy * y / z + cy) in continuous pixel
    coordinates where the image spans [0, width] x [0, height].
  * Yaw is a rotation about the camera's own y axis; a positive angle turns the
    camera toward +x, so new content enters on the RIGHT of the image.

A `Camera` is a frozen dataclass pytree: `viewmat` and the four intrinsics are
array leaves (differentiable, batchable), `width` and `height` are static.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "Camera",
    "yaw_matrix",
    "make_camera",
    "rotate_yaw",
    "translate",
    "move_backward",
    "resize",
    "crop",
    "pad",
    "fx_from_hfov",
]


@dataclasses.dataclass(frozen=True)
class Camera:
  """Pinhole camera. `viewmat [4,4]` world-to-camera; fx, fy, cx, cy scalars in px."""

  fx: jax.Array
  fy: jax.Array
  cx: jax.Array
  cy: jax.Array
  viewmat: jax.Array
  width: int = dataclasses.field(metadata=dict(static=True), default=0)
  height: int = dataclasses.field(metadata=dict(static=True), default=0)

  @property
  def K(self) -> jax.Array:  # pylint: disable=invalid-name
    """3x3 intrinsics matrix."""
    z = jnp.zeros_like(jnp.asarray(self.fx))
    o = jnp.ones_like(z)
    return jnp.stack([
        jnp.stack([self.fx, z, self.cx]),
        jnp.stack([z, self.fy, self.cy]),
        jnp.stack([z, z, o]),
    ])

  @property
  def camera_center(self) -> jax.Array:
    """Camera centre in world coordinates [3]: -R^T t."""
    r = self.viewmat[:3, :3]
    return -r.T @ self.viewmat[:3, 3]


jax.tree_util.register_dataclass(Camera)


def make_camera(*, fx, fy, cx, cy, width: int, height: int, viewmat=None) -> Camera:
  """Builds a camera; `viewmat` defaults to the identity (camera at the origin)."""
  _check_size(width, height)
  if viewmat is None:
    viewmat = np.eye(4, dtype=np.float32)
  viewmat = jnp.asarray(viewmat, jnp.float32)
  if viewmat.shape != (4, 4):
    raise ValueError(f"viewmat must be 4x4, got {viewmat.shape}")
  f32 = lambda v: jnp.asarray(v, jnp.float32)
  return Camera(f32(fx), f32(fy), f32(cx), f32(cy), viewmat, int(width), int(height))


def fx_from_hfov(hfov_deg: float, width: int) -> float:
  """Focal length in pixels for a horizontal field of view in degrees."""
  if not 0.0 < hfov_deg < 180.0:
    raise ValueError(f"horizontal FOV must be in (0, 180) degrees, got {hfov_deg}")
  return 0.5 * width / math.tan(math.radians(hfov_deg) / 2.0)


def yaw_matrix(angle_deg) -> jax.Array:
  """4x4 rotation about the camera y axis that turns the view toward +x.

  Left-multiplying a world-to-camera matrix by this yields the yawed camera. A
  point straight ahead (0, 0, 1) of the old camera lands at negative x in the new
  one, i.e. the camera has turned to the right.
  """
  a = jnp.deg2rad(jnp.asarray(angle_deg, jnp.float32))
  c, s = jnp.cos(a), jnp.sin(a)
  z, o = jnp.zeros_like(a), jnp.ones_like(a)
  # New camera axes expressed in old camera coordinates: x' = (c, 0, -s), z' = (s, 0, c).
  return jnp.stack([
      jnp.stack([c, z, -s, z]),
      jnp.stack([z, o, z, z]),
      jnp.stack([s, z, c, z]),
      jnp.stack([z, z, z, o]),
  ])


def rotate_yaw(camera: Camera, angle_deg) -> Camera:
  """Yaws the camera about its own centre and y axis (positive = toward +x)."""
  return dataclasses.replace(camera, viewmat=yaw_matrix(angle_deg) @ camera.viewmat)


def translate(camera: Camera, offset_cam) -> Camera:
  """Moves the camera by `offset_cam [3]`, expressed in its own axes (metres).

  The camera centre moves by +offset in camera axes, so world points move by
  -offset in camera coordinates.
  """
  t = jnp.eye(4, dtype=camera.viewmat.dtype)
  t = t.at[:3, 3].set(-jnp.asarray(offset_cam, camera.viewmat.dtype))
  return dataclasses.replace(camera, viewmat=t @ camera.viewmat)


def move_backward(camera: Camera, distance) -> Camera:
  """Moves the camera `distance` metres along its own -z axis (the published 'backward' pose)."""
  return translate(camera, jnp.stack([0.0, 0.0, -jnp.asarray(distance, jnp.float32)]))


def _check_size(width: int, height: int) -> None:
  if width <= 0 or height <= 0:
    raise ValueError(f"image size must be positive, got {width}x{height}")


def resize(camera: Camera, width: int, height: int) -> Camera:
  """Intrinsics for the image resized to `width x height` (pixel-centre aligned)."""
  _check_size(width, height)
  sx = width / camera.width
  sy = height / camera.height
  # Continuous coordinates scale exactly: u' = sx * u, so cx' = sx * cx.
  return Camera(camera.fx * sx, camera.fy * sy, camera.cx * sx, camera.cy * sy,
                camera.viewmat, int(width), int(height))


def crop(camera: Camera, left: int, top: int, width: int, height: int) -> Camera:
  """Intrinsics for the sub-image [top:top+height, left:left+width]."""
  _check_size(width, height)
  if left < 0 or top < 0 or left + width > camera.width or top + height > camera.height:
    raise ValueError(
        f"crop ({left},{top},{width}x{height}) outside the {camera.width}x{camera.height} image")
  return Camera(camera.fx, camera.fy, camera.cx - left, camera.cy - top, camera.viewmat,
                int(width), int(height))


def pad(camera: Camera, left: int, top: int, right: int, bottom: int) -> Camera:
  """Intrinsics for the image zero-padded by the given pixel counts."""
  if min(left, top, right, bottom) < 0:
    raise ValueError(f"padding must be >= 0, got {(left, top, right, bottom)}")
  return Camera(camera.fx, camera.fy, camera.cx + left, camera.cy + top, camera.viewmat,
                int(camera.width + left + right), int(camera.height + top + bottom))
