"""fd_jax: monocular 3D scene completion with Gaussian splatting and diffusion, in JAX."""

from fd_jax.render import camera, gaussians, rasterizer, sh
from fd_jax.render.camera import Camera
from fd_jax.render.gaussians import GaussianScene
from fd_jax.render.rasterizer import (
    Capacity,
    RasterOutput,
    plan_capacity,
    rasterize,
    render,
)

__all__ = [
    "camera",
    "gaussians",
    "rasterizer",
    "sh",
    "Camera",
    "GaussianScene",
    "Capacity",
    "RasterOutput",
    "plan_capacity",
    "rasterize",
    "render",
]
