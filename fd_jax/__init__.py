"""fd_jax: monocular 3D scene completion with Gaussian splatting and diffusion, in JAX."""

from fd_jax.splatting import camera, gaussians, ply, rasterizer, sh
from fd_jax.splatting.camera import Camera
from fd_jax.splatting.gaussians import GaussianScene
from fd_jax.splatting.ply import read_ply, write_ply
from fd_jax.splatting.rasterizer import (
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
    "ply",
    "sh",
    "Camera",
    "GaussianScene",
    "Capacity",
    "RasterOutput",
    "plan_capacity",
    "rasterize",
    "render",
    "read_ply",
    "write_ply",
]
