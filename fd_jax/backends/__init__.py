"""Host-side stages (captioning, inpainting, depth) behind `typing.Protocol` interfaces.

`protocols` defines the call shapes, `basic` the backends that need only the core,
`registry` maps config names to factories (`register` adds one, of any kind, predictors
included); the real-model backends (`diffusion_inpaint`, `vlm_caption`, `learned_depth`,
`patchmatch_inpaint`) need an optional extra and are imported only when built (never at
`import fd_jax`).
"""

from fd_jax.backends.basic import (
                                   ConstantDepth,
                                   FileDepth,
                                   MappingCaptioner,
                                   OpenCVInpainter,
                                   RenderedDepth,
                                   StaticCaptioner,
                                   complete_depth,
                                   inpaint_arguments,
)
from fd_jax.backends.protocols import Captioner, DepthEstimator, Inpainter
from fd_jax.backends.registry import (
                                   CAPTIONERS,
                                   DEPTH_ESTIMATORS,
                                   FIELDS,
                                   INPAINTERS,
                                   KINDS,
                                   REGISTRY_KINDS,
                                   build,
                                   check_backend_name,
                                   check_name,
                                   make_backend,
                                   register,
                                   registered,
)

__all__ = [
    "Captioner", "Inpainter", "DepthEstimator",
    "StaticCaptioner", "MappingCaptioner", "OpenCVInpainter", "FileDepth", "ConstantDepth",
    "RenderedDepth", "complete_depth", "inpaint_arguments",
    "KINDS", "REGISTRY_KINDS", "FIELDS", "CAPTIONERS", "INPAINTERS", "DEPTH_ESTIMATORS", "register", "registered",
    "check_name", "build", "check_backend_name", "make_backend",
]
