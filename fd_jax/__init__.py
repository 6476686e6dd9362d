"""fd_jax: monocular 3D scene completion with Gaussian splatting and diffusion, in JAX.

The public API below is imported on first use (PEP 562), so that `import fd_jax` and the
programs' command-line handling (`fd_jax.cli`) do not import JAX: a mistyped flag is
answered before the ~2 s JAX import.
"""

import importlib

_MODULES = ("camera", "gaussians", "rasterizer", "ply", "sh")
_NAMES = {
    "Camera": "fd_jax.splatting.camera",
    "GaussianScene": "fd_jax.splatting.gaussians",
    "Capacity": "fd_jax.splatting.rasterizer",
    "RasterOutput": "fd_jax.splatting.rasterizer",
    "plan_capacity": "fd_jax.splatting.rasterizer",
    "rasterize": "fd_jax.splatting.rasterizer",
    "render": "fd_jax.splatting.rasterizer",
    "read_ply": "fd_jax.splatting.ply",
    "write_ply": "fd_jax.splatting.ply",
}

__all__ = [*_MODULES, *_NAMES]


def __getattr__(name):
  if name in _MODULES:
    value = importlib.import_module(f"fd_jax.splatting.{name}")
  elif name in _NAMES:
    value = getattr(importlib.import_module(_NAMES[name]), name)
  else:
    raise AttributeError(f"module 'fd_jax' has no attribute {name!r}")
  globals()[name] = value
  return value


def __dir__():
  return sorted(set(globals()) | set(__all__))
