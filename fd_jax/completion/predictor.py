"""Per-pixel Gaussian predictors (Flash3D-style): image + depth -> camera-space Gaussians.

  image [H, W, 3] float32 in [0, 1]; depth [H, W] float32 camera z in metres (> 0).
  The Gaussian of pixel (u, v) sits on its ray at the given depth:
    mean = depth * K^-1 [u + 0.5, v + 0.5, 1]   (camera coordinates, OpenCV axes).
  Output scenes are in CAMERA coordinates of the given camera, with
  N = (H + 2b) * (W + 2b) * layers Gaussians in row-major pixel order (layer-major when
  there are several layers), where b is the predictor's `border` (px per side; 0 except
  for Flash3D keeping its padding band), so the Gaussian of pixel i of layer l is at index
  l * (H + 2b) * (W + 2b) + i. `merge.to_world` moves them (means and rotations) into
  world space.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import ClassVar, Protocol

import jax
import jax.numpy as jnp

from fd_jax.splatting import camera as camera_lib
from fd_jax.splatting import gaussians as gs

__all__ = ["GaussianPredictor", "GeometricPredictor", "pixel_rays", "unproject"]


class GaussianPredictor(Protocol):
  """image [H,W,3], depth [H,W], camera -> camera-space GaussianScene (see module doc)."""

  border: int  # Gaussians for `border` px outside the image on every side (layout above)

  def __call__(self, image: jax.Array, depth: jax.Array,
               camera: camera_lib.Camera) -> gs.GaussianScene:
    ...


@jax.jit
def pixel_rays(camera: camera_lib.Camera) -> jax.Array:
  """Rays K^-1 [u + 0.5, v + 0.5, 1] of every pixel, [H, W, 3] with z = 1."""
  v, u = jnp.meshgrid(jnp.arange(camera.height, dtype=jnp.float32),
                      jnp.arange(camera.width, dtype=jnp.float32), indexing="ij")
  x = (u + 0.5 - camera.cx) / camera.fx
  y = (v + 0.5 - camera.cy) / camera.fy
  return jnp.stack([x, y, jnp.ones_like(x)], -1)


def unproject(depth: jax.Array, camera: camera_lib.Camera) -> jax.Array:
  """Camera-space points [H, W, 3] of a depth map (camera z)."""
  return pixel_rays(camera) * depth[..., None]


def _ray_quats(rays: jax.Array) -> jax.Array:
  """Quaternions [H*W, 4] rotating local +z onto each (unit) ray direction."""
  d = rays / jnp.linalg.norm(rays, axis=-1, keepdims=True)
  # Half-way quaternion between z = (0, 0, 1) and d: (1 + d.z, z x d).
  w = 1.0 + d[..., 2]
  q = jnp.stack([w, -d[..., 1], d[..., 0], jnp.zeros_like(w)], -1)
  return gs.normalize_quats(q.reshape(-1, 4))


@dataclasses.dataclass(frozen=True)
class GeometricPredictor:
  """Places one (or two) Gaussians per pixel on the given depth, no learning.

  Std dev across the ray = `scale_factor` * depth / focal (the pixel footprint), along
  the ray `thickness` times that, so surfaces are thin discs facing the camera.
  Colour is the pixel colour (SH DC), opacity constant. The optional second layer sits
  `second_layer_offset` (relative) behind the first with its own footprint
  (`second_layer_scale_factor`, 0 = `scale_factor`) and opacity. With
  `second_layer_edge_ratio` > 0, a pixel on the near side of a depth edge (its 3x3
  neighbourhood holds a valid depth more than that ratio deeper) gets, instead, the
  deepest neighbour's depth and colour on its own ray: the background extended one pixel
  behind the edge. Hidden at I0's camera and in rotations (same ray), it is what a moving
  camera sees first in the strip the foreground uncovers, instead of a smear of the
  foreground's colour (docs/pipeline.md "R0").

  Sharp in front, smooth behind: a small front footprint makes the render at the
  input camera nearly exact (a neighbour's alpha at a pixel centre is ~exp(-1/(2 var))),
  but leaves gaps between pixel centres when the view rotates; a wider second layer
  behind fills exactly those gaps (it shows only where the front's alpha is low). On
  real photographs (astronaut, chelsea) this two-layer R0 alone matches the exact
  homography warp to 34-39 dB at yaw +-10..30 and 43-49 dB at yaw 0 (docs/results.md),
  where one layer of any footprint trades one against the other (0.5 on chelsea: 32-33
  dB rotated, 35 dB at yaw 0).
  """

  scale_factor: float = 0.8
  thickness: float = 0.1
  opacity: float = 0.95
  sh_degree: int = 0
  second_layer: bool = False
  second_layer_offset: float = 0.05
  second_layer_opacity: float = 0.5
  second_layer_scale_factor: float = 0.0
  second_layer_edge_ratio: float = 0.0
  border: ClassVar[int] = 0  # one Gaussian per image pixel only

  def __call__(self, image, depth, camera) -> gs.GaussianScene:
    image = jnp.asarray(image, jnp.float32)
    depth = jnp.asarray(depth, jnp.float32)
    if image.shape[:2] != (camera.height, camera.width) or depth.shape != image.shape[:2]:
      raise ValueError(f"image {image.shape} / depth {depth.shape} do not match the "
                       f"{camera.width}x{camera.height} camera")
    return _geometric_scene(self, image, depth, camera)


def _deepest_neighbour(depth, image):
  """(depth [H, W], colour [H, W, 3]) of the deepest valid pixel of each pixel's 3x3
  neighbourhood (itself included; invalid depths, non-finite or <= 0, never win)."""
  h, w = depth.shape
  best_d = jnp.where(jnp.isfinite(depth) & (depth > 0), depth, -jnp.inf)
  best_c = image
  d = jnp.pad(best_d, 1, constant_values=-jnp.inf)
  c = jnp.pad(image, ((1, 1), (1, 1), (0, 0)))
  for dy in (-1, 0, 1):
    for dx in (-1, 0, 1):
      if dy == dx == 0:
        continue
      nd = d[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
      better = nd > best_d
      best_d = jnp.where(better, nd, best_d)
      best_c = jnp.where(better[..., None], c[1 + dy:1 + dy + h, 1 + dx:1 + dx + w], best_c)
  return best_d, best_c


@functools.partial(jax.jit, static_argnums=0)
def _geometric_scene(p: GeometricPredictor, image, depth, camera) -> gs.GaussianScene:
  """GeometricPredictor's scene, one compiled program per predictor and image size (an
  eager call would compile each of its ops)."""
  rays = pixel_rays(camera)
  quats = _ray_quats(rays)
  focal = 0.5 * (camera.fx + camera.fy)
  layers = [(depth, image, p.opacity, p.scale_factor)]
  if p.second_layer:
    back, colour = depth * (1.0 + p.second_layer_offset), image
    if p.second_layer_edge_ratio > 0:
      far, far_colour = _deepest_neighbour(depth, image)
      edge = (far > depth * (1.0 + p.second_layer_edge_ratio)) & (depth > 0)
      back = jnp.where(edge, far, back)
      colour = jnp.where(edge[..., None], far_colour, colour)
    layers.append((back, colour, p.second_layer_opacity,
                   p.second_layer_scale_factor or p.scale_factor))
  scenes = []
  for layer_depth, layer_colour, opacity, scale_factor in layers:
    means = (rays * layer_depth[..., None]).reshape(-1, 3)
    # Distance along the ray grows like depth * |ray|; the footprint with it.
    footprint = scale_factor * layer_depth.reshape(-1) / focal
    footprint = footprint * jnp.linalg.norm(rays, axis=-1).reshape(-1)
    scales = jnp.stack([footprint, footprint, p.thickness * footprint], -1)
    n = means.shape[0]
    scenes.append(gs.make_scene(
        means=means, quats=quats, scales=scales, opacities=jnp.full((n,), opacity),
        colors=layer_colour.reshape(-1, 3), sh_degree=p.sh_degree,
        valid=jnp.isfinite(layer_depth.reshape(-1)) & (layer_depth.reshape(-1) > 0)))
  return scenes[0] if len(scenes) == 1 else gs.concatenate(scenes)
