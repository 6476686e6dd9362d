"""Registries: a config string -> a factory `factory(config) -> backend`.

One table, one registry per kind (`KINDS`), each named by `config[kind].backend`:
  caption   -> a `Captioner`        (`config.caption.backend`)
  inpaint   -> an `Inpainter`       (`config.inpaint.backend`)
  depth     -> a `DepthEstimator`   (`config.depth.backend`)
  predictor -> a `GaussianPredictor` (`config.predictor.backend`; registered by
               `fd_jax.completion.stages`, which sits above this layer)
and, for the merge optimisation (registered by `fd_jax.completion.losses` / `optimise`):
  loss      -> factory(settings) -> loss(render, target)   (`config.optimise.loss`)
  optimizer -> factory(learning_rate) -> optax transform   (`config.optimise.optimizer`)
`register(kind, name, factory)` adds a name (an existing one only with `overwrite=True`),
`check_name` / `build` look names up. An unknown name raises a `UserError` listing the
known ones. Real-model backends
(diffusion, VLMs, learned depth, PatchMatch) live in their own modules and need
optional extras; they register here through `_lazy`, which imports the module only
when the backend is built and turns a missing extra into a `UserError` naming it, so
this module (and the core) never imports torch, diffusers or transformers.
"""

from __future__ import annotations

import importlib
import os
from typing import Callable

from fd_jax.backends.basic import (
  ConstantDepth,
  FileDepth,
  MappingCaptioner,
  OpenCVInpainter,
  RenderedDepth,
  StaticCaptioner,
)
from fd_jax.errors import UserError

__all__ = ["KINDS", "REGISTRY_KINDS", "FIELDS", "CAPTIONERS", "INPAINTERS", "DEPTH_ESTIMATORS", "register", "registered",
           "check_name", "build", "check_backend_name", "make_backend"]


def _lazy(module: str, factory: str, *, key: str, name: str, extra: str,
          needs: tuple[str, ...]) -> Callable:
  """A factory that checks the extra, imports `fd_jax.backends.<module>` and calls its `factory`."""

  def make(config):
    from fd_jax.backends import torch_device  # pylint: disable=g-import-not-at-top
    torch_device.require_extra(needs, extra=extra, what=f"{key}.backend={name}")
    return getattr(importlib.import_module(f"fd_jax.backends.{module}"), factory)(config)

  return make


_TORCH = ("torch", "transformers")

CAPTIONERS: dict[str, Callable] = {
    "static": lambda c: StaticCaptioner(c.caption.prompt),
    # In the Replica-20 layout the mapping sits at input/image_prompt_mapping.json.
    "mapping": lambda c: MappingCaptioner(c.caption.mapping_file or (
        os.path.join(c.input.dataset, "input", "image_prompt_mapping.json")
        if c.input.dataset else "")),
    "transformers_vlm": _lazy("vlm_caption", "make_vlm", key="caption",
                              name="transformers_vlm", extra="vlm", needs=_TORCH),
}
INPAINTERS: dict[str, Callable] = {
    "opencv_telea": lambda c: OpenCVInpainter("telea", c.inpaint.radius),
    "opencv_ns": lambda c: OpenCVInpainter("ns", c.inpaint.radius),
    "patchmatch": _lazy("patchmatch_inpaint", "make_patchmatch", key="inpaint",
                        name="patchmatch", extra="patchmatch", needs=("patchmatch",)),
    "sd2_inpaint": _lazy("diffusion_inpaint", "make_sd2", key="inpaint", name="sd2_inpaint",
                         extra="diffusion", needs=_TORCH + ("diffusers",)),
    "sdxl_inpaint": _lazy("diffusion_inpaint", "make_sdxl", key="inpaint",
                          name="sdxl_inpaint", extra="diffusion", needs=_TORCH + ("diffusers",)),
}
DEPTH_ESTIMATORS: dict[str, Callable] = {
    "rendered": lambda c: RenderedDepth(),
    "constant": lambda c: ConstantDepth(c.depth.constant),
    "file": lambda c: FileDepth(c.input.depth, c.input.depth_png_scale),
    "transformers_depth": _lazy("learned_depth", "make_depth", key="depth",
                                name="transformers_depth", extra="depth", needs=_TORCH),
}


# The run's stages: the config section whose `backend` field names each kind's choice is
# the kind itself.
KINDS = ("caption", "inpaint", "depth", "predictor")
_TABLE: dict[str, dict[str, Callable]] = {
    "caption": CAPTIONERS, "inpaint": INPAINTERS, "depth": DEPTH_ESTIMATORS, "predictor": {},
    "loss": {}, "optimizer": {}}
REGISTRY_KINDS = tuple(_TABLE)  # every kind `register` takes
FIELDS = {**{k: f"{k}.backend" for k in KINDS}, "loss": "optimise.loss",
          "optimizer": "optimise.optimizer"}  # the config field naming each kind's choice


def registered(kind: str) -> dict[str, Callable]:
  """The live registry of `kind` (name -> factory); add to it with `register`."""
  if kind not in _TABLE:
    raise UserError(f"unknown backend kind {kind!r}; choose one of {list(REGISTRY_KINDS)}")
  return _TABLE[kind]


def register(kind: str, name: str, factory: Callable, *, overwrite: bool = False) -> Callable:
  """Makes `--config.<FIELDS[kind]>=<name>` choose `factory`; returns `factory`.

  `kind` is one of `REGISTRY_KINDS`; a stage's factory is `factory(config)`, a loss's
  `factory(settings)`, an optimiser's `factory(learning_rate)`. A name already registered (a built-in one included) is an
  error unless `overwrite=True` replaces it.
  """
  table = registered(kind)
  if not isinstance(name, str) or not name:
    raise UserError(f"register({kind!r}, {name!r}, ...): the name must be a non-empty string")
  if not callable(factory):
    raise UserError(f"register({kind!r}, {name!r}, ...): the factory must be callable as "
                    "factory(config) -> backend")
  if name in table and not overwrite:
    raise UserError(f"{kind} backend {name!r} is already registered; pick another name or "
                    "pass overwrite=True to replace it")
  table[name] = factory
  return factory


def check_name(kind: str, name: str) -> None:
  """Unknown names (or kinds) are a UserError listing the choices."""
  check_backend_name(registered(kind), kind, name)


def build(kind: str, config):
  """The backend `config[kind].backend` names, built from the config."""
  return make_backend(registered(kind), kind, config[kind].backend, config)


def check_backend_name(registry: dict[str, Callable], kind: str, name: str) -> None:
  """Unknown names are a UserError listing the choices."""
  if name not in registry:
    raise UserError(f"unknown {kind} backend {name!r}; choose one of {sorted(registry)}")


def make_backend(registry: dict[str, Callable], kind: str, name: str, config):
  """Instantiates `name` from `registry` (see `check_backend_name`)."""
  check_backend_name(registry, kind, name)
  return registry[name](config)
