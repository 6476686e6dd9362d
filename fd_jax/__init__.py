"""fd_jax: monocular 3D scene completion with Gaussian splatting and diffusion, in JAX."""

from fd_jax import camera
from fd_jax import gaussians
from fd_jax import rasterizer
from fd_jax import sh
from fd_jax.camera import Camera
from fd_jax.gaussians import GaussianScene
from fd_jax.rasterizer import Capacity, RasterOutput, plan_capacity, rasterize, render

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
