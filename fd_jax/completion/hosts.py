"""The run's host stages and predictor: objects the caller gives, or built from the config.

`Hosts` has one optional field per stage, each an object of its protocol:

  captioner        `fd_jax.backends.Captioner`       (image, *, image_name="") -> str
  inpainter        `fd_jax.backends.Inpainter`       (image, mask, *, prompt, seed) -> image
  depth_estimator  `fd_jax.backends.DepthEstimator`  (image, *, rendered_depth=None,
                                                      observed=None) -> depth
  predictor        `fd_jax.completion.predictor.GaussianPredictor`
                   (image, depth, camera) -> camera-space scene; has an int `border`

A field left None is built from the config's registry name (`config[kind].backend`, kind
in `KIND_OF`; `fd_jax.backends.register` adds names). Numpy shapes and units: see
`fd_jax.backends.protocols` and `fd_jax.completion.predictor`.
"""

from __future__ import annotations

import dataclasses

from fd_jax import backends
from fd_jax.completion import stages
from fd_jax.completion.predictor import GaussianPredictor
from fd_jax.errors import UserError

__all__ = ["Hosts", "KIND_OF", "resolve"]

KIND_OF = {"captioner": "caption", "inpainter": "inpaint", "depth_estimator": "depth",
           "predictor": "predictor"}  # field -> registry kind (= its config section)


@dataclasses.dataclass(frozen=True)
class Hosts:
  """Stage objects to use instead of the config's registry names (None: from the config)."""

  captioner: backends.Captioner | None = None
  inpainter: backends.Inpainter | None = None
  depth_estimator: backends.DepthEstimator | None = None
  predictor: GaussianPredictor | None = None

  def given(self) -> tuple[str, ...]:
    """The registry kinds ("caption", "inpaint", ...) given as objects."""
    return tuple(KIND_OF[f] for f in KIND_OF if getattr(self, f) is not None)


def check(hosts) -> None:
  """`hosts` is None or a `Hosts` of callables (a predictor with an int `border`)."""
  if hosts is None:
    return
  if not isinstance(hosts, Hosts):
    raise UserError(f"hosts must be a fd_jax.completion.pipeline.Hosts, got "
                    f"{type(hosts).__name__}; wrap the objects: Hosts(inpainter=...)")
  for field in KIND_OF:
    obj = getattr(hosts, field)
    if obj is not None and not callable(obj):
      raise UserError(f"Hosts.{field} is a {type(obj).__name__}, which is not callable; "
                      f"give an object with the {field}'s __call__ (fd_jax.completion.hosts)")
  border = getattr(hosts.predictor, "border", None)
  if hosts.predictor is not None and (isinstance(border, bool) or not isinstance(border, int)
                                      or border < 0):
    raise UserError(f"Hosts.predictor needs an int attribute border >= 0 (the px its layout "
                    f"adds per side, usually 0), got {border!r}")


def resolve(config, hosts: Hosts | None = None) -> Hosts:
  """Every field set: the given objects, the rest built from the config (in field order)."""
  check(hosts)
  hosts = hosts or Hosts()
  built = {}
  for field, kind in KIND_OF.items():
    given = getattr(hosts, field)
    built[field] = given if given is not None else (
        stages.make_predictor(config) if kind == "predictor" else backends.build(kind, config))
  return Hosts(**built)
