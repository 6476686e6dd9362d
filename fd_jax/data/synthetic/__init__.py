"""Procedural indoor room rendered by analytic ray casting (the embedded demo scene).

The scene is independent of any splatting code: a closed box room with axis-aligned
furniture, rendered by exact ray / box intersection with procedural textures and
analytic Lambertian lighting, so an image and its exact depth exist for any pose.

Units and conventions (shared with `fd_jax.splatting.camera`):
  * World coordinates in metres with OpenCV-like axes: x right, y DOWN, z forward. The
    floor is the plane y = 0, the ceiling y = -room height, the front wall z = 0 (behind
    the default camera) and the back wall z = room depth; side walls at x = -+width / 2.
  * Cameras: `viewmat [4,4]` world-to-camera, intrinsics in pixels, pixel (u, v) centred at
    (u + 0.5, v + 0.5). Any object with `fx, fy, cx, cy, viewmat, width, height`
    (e.g. `fd_jax.splatting.camera.Camera`) is accepted; fields are read with `np.asarray`.
  * `render_view` returns `rgb [H,W,3] float32` in [0, 1] (sRGB-encoded display values;
    the supersamples are blurred by a Gaussian camera PSF and averaged in LINEAR colour
    before encoding) and
    `depth [H,W] float32`: camera-space z in metres (not ray length) of the first surface
    hit by the ray through the pixel centre. The room is closed, so every pixel hits.

A `Room` is a frozen dataclass of numpy arrays: K boxes `box_min / box_max [K,3]`, per
surface (6 room faces, then the K boxes) material ids, linear-RGB colours and texture
parameters, L point lights and the seeded noise waves used by the textures. Everything is
a pure function of the seed.

Modules: `room` (the `Room` arrays, surface numbering, material ids, texture slots),
`layout` (`make_room`), `textures` (colour, filtered patterns, noise), `materials` and
`pictures` (the procedural surfaces), `tracing` (ray casting, shading, `render_view`),
`cameras` (`default_camera`, `look_camera`), `captions` (`describe`).
"""

from fd_jax.data.synthetic.cameras import (DEFAULT_CAMERA_PITCH_DEG, DEFAULT_CAMERA_POSITION,
                                           default_camera, look_camera)
from fd_jax.data.synthetic.captions import describe
from fd_jax.data.synthetic.layout import make_room
from fd_jax.data.synthetic.room import Room
from fd_jax.data.synthetic.tracing import render_view, render_yaw_views

__all__ = [
    "Room",
    "make_room",
    "describe",
    "default_camera",
    "look_camera",
    "render_view",
    "render_yaw_views",
    "DEFAULT_CAMERA_POSITION",
    "DEFAULT_CAMERA_PITCH_DEG",
]
