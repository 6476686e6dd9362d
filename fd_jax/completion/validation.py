"""Checks of a run's config and input, before any work or output: each bad value is a
one-line `fd_jax.errors.UserError` naming the field and the fix."""

from __future__ import annotations

import math

from fd_jax import backends
from fd_jax.completion import colour_fit
from fd_jax.completion import hosts as hosts_lib
from fd_jax.completion import optimise
from fd_jax.completion import outputs
from fd_jax.completion import path_video
from fd_jax.completion import schedule as schedule_lib
from fd_jax.data import inputs
from fd_jax.errors import UserError

__all__ = ["validate_config", "check_callbacks", "check_input_depth"]


def validate_config(config, hosts: hosts_lib.Hosts | None = None) -> None:
  """Checks everything that can be checked before any work or output. A stage given as
  an object in `hosts` is not looked up by its config name."""
  hosts_lib.check(hosts)
  given = hosts.given() if hosts is not None else ()
  schedule_lib.poses_from_config(config.schedule)
  for kind in backends.KINDS:  # the registry table: the same names `register` adds
    if kind not in given:
      backends.check_name(kind, config[kind].backend)
  optimise.check_config(config.optimise)
  colour_fit.check_config(config.r0_fit)
  if config.optimise.geometry not in ("auto", "on", "off"):
    raise UserError(f"optimise.geometry {config.optimise.geometry!r} is unknown; use auto, on "
                    "or off")
  if config.depth.input_backend not in ("auto", "constant", "model"):
    raise UserError(f"depth.input_backend {config.depth.input_backend!r} is unknown; use auto, "
                    "constant or model")
  if (config.depth.input_backend == "model" and config.depth.backend == "rendered"
      and "depth" not in given):
    raise UserError("depth.input_backend=model estimates I0's depth with depth.backend, which "
                    "is 'rendered' (it needs a scene); set e.g. "
                    "--config.depth.backend=transformers_depth")
  if not float(config.output.eval_backward) >= 0:
    raise UserError(f"output.eval_backward must be >= 0 metres, got {config.output.eval_backward}")
  path_video.check_config(config.output)
  outputs.check_config(config.output)
  if config.output.turntable_format not in ("mp4", "gif"):
    raise UserError(f"output.turntable_format {config.output.turntable_format!r} is unknown; "
                    "use mp4 or gif")
  inputs.check_working_size(config.input)
  ratio = config.predictor.second_layer_edge_ratio
  if isinstance(ratio, bool) or not isinstance(ratio, (int, float)) or not ratio >= 0 \
      or not math.isfinite(ratio):
    raise UserError(f"predictor.second_layer_edge_ratio={ratio!r} must be a number >= 0 (the "
                    "relative depth step that makes a pixel a depth edge; 0 = off)")
  for name, value, low in (
      ("predictor.new_view_downsample", config.predictor.new_view_downsample, 1),
      ("optimise.crop_pixels", config.optimise.crop_pixels, 0)):
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
      raise UserError(f"{name}={value!r} must be an integer of at least {low}")


def check_callbacks(callbacks) -> None:
  """`callbacks` is a sequence of callables `callback(event)`."""
  if callable(callbacks) or isinstance(callbacks, (str, bytes)):
    raise UserError("callbacks must be a sequence of callables: pass callbacks=[f], not f")
  for c in callbacks:
    if not callable(c):
      raise UserError(f"callbacks holds a {type(c).__name__}, which is not callable; pass "
                      "functions or objects with __call__(event)")


def check_input_depth(config, view, eval_poses) -> None:
  """A translating pose needs I0's depth (a plane is exact only for pure rotations)."""
  if view.depth is None and config.depth.input_backend == "auto" and any(
      not p.is_pure_rotation for p in eval_poses):
    raise UserError("no depth for the input image, and a pose translates the camera (where "
                    "depth matters): pass --config.input.depth=FILE, "
                    "--config.depth.input_backend=constant, or =model with a learned "
                    "depth.backend")
