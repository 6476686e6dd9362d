"""The evaluation's methods: a name, a kind and pipeline overrides (`config.variants`).

Kinds (`KINDS`; fd_jax.evaluation.runner's docstring says what each does): `pipeline`,
`r0_only`, `warp_inpaint_2d`, `warp_homography`, `warp_depth_2d`. A variant is
`method(kind, **pipeline_overrides)` in a config (a ConfigDict with `kind` and dotted
override keys); `methods_from_config` checks every name and override before any work.
"""

from __future__ import annotations

import dataclasses
import warnings

import ml_collections

from fd_jax.errors import UserError
from fd_jax.evaluation import table as eval_table

__all__ = ["KINDS", "TWO_D_KINDS", "DEPRECATED", "Method", "method_label", "method_from_config",
           "methods_from_config", "apply_overrides"]

KINDS = ("pipeline", "r0_only", "warp_inpaint_2d", "warp_homography", "warp_depth_2d")
TWO_D_KINDS = ("warp_inpaint_2d", "warp_homography", "warp_depth_2d")
# Old names (of a kind and of the configs' method) -> the new ones; they warn.
DEPRECATED = {"flash3d_only": "r0_only"}


def _renamed(old: str, what: str) -> str:
  new = DEPRECATED[old]
  warnings.warn(f"evaluation {what} {old!r} is deprecated; use {new!r}", FutureWarning,
                stacklevel=3)
  return new


@dataclasses.dataclass(frozen=True)
class Method:
  """A named way of producing the evaluation views: a kind plus pipeline overrides."""

  name: str
  kind: str
  overrides: tuple[tuple[str, object], ...] = ()


def method_label(method: Method, pipeline_config) -> str:
  """What the tables call a method: its name, or for `r0_only` which predictor made R0
  ("R0 only (geometric)", "R0 only (flash3d)")."""
  if method.kind == "r0_only":
    return f"R0 only ({pipeline_config.predictor.backend})"
  return method.name


def _flatten(tree, prefix: str = "") -> list[tuple[str, object]]:
  """Nested dicts -> [(dotted key, leaf value)], in insertion order."""
  out = []
  for k, v in tree.items():
    if isinstance(v, (dict, ml_collections.ConfigDict)):
      out += _flatten(v, f"{prefix}{k}.")
    else:
      out.append((f"{prefix}{k}", v))
  return out


def method_from_config(name: str, spec) -> Method:
  """A `Method` from a config entry {"kind": ..., "pipeline": {section: {field: value}}}
  (`configs.eval_replica20.method`)."""
  if not isinstance(spec, (dict, ml_collections.ConfigDict)) or "kind" not in spec:
    raise UserError(f"method {name!r} must be a config dict with a 'kind' (see "
                    "configs/eval_replica20.py `method`), got {spec!r}")
  kind = str(spec["kind"])
  if kind in DEPRECATED:
    kind = _renamed(kind, "method kind")
  if kind not in KINDS:
    raise UserError(f"method {name!r}: unknown kind {kind!r}; use one of {', '.join(KINDS)}")
  unknown = sorted(set(spec) - {"kind", "pipeline"})
  if unknown:
    raise UserError(f"method {name!r}: unknown entries {unknown}; a method has 'kind' and "
                    "'pipeline' (overrides)")
  return Method(name, kind, tuple(_flatten(spec.get("pipeline", {}))))


def methods_from_config(config) -> list[Method]:
  """`config.methods` (comma-separated names) looked up in `config.variants`."""
  names = [n.strip() for n in str(config.methods).split(",") if n.strip()]
  if not names:
    raise UserError("config.methods is empty; list methods, e.g. "
                    "--config.methods=flashdreamer,r0_only")
  if len(set(names)) != len(names):
    raise UserError(f"config.methods lists a method twice: {config.methods}")
  out = []
  for n in names:
    if n in DEPRECATED and n not in config.variants:
      n = _renamed(n, "method")
      if n in names:
        raise UserError(f"config.methods lists {n} twice (once as its old name)")
    if n not in config.variants:
      raise UserError(f"unknown method {n!r}; the config defines {', '.join(config.variants)}")
    if n == eval_table.CONSISTENCY:
      raise UserError(f"a method cannot be named {n!r} (table.json keeps the consistency "
                      "under that key); rename the variant")
    m = method_from_config(n, config.variants[n])
    apply_overrides(config.pipeline, m.overrides)  # checks every key now
    out.append(m)
  return out


def apply_overrides(pipeline_config, overrides):
  """A copy of `pipeline_config` with dotted-key overrides applied (types checked)."""
  cfg = pipeline_config.copy_and_resolve_references()
  with cfg.unlocked():
    for key, value in overrides:
      node, parts = cfg, key.split(".")
      for p in parts[:-1]:
        if p not in node:
          raise UserError(f"override {key}: no config section {p!r}")
        node = node[p]
      if parts[-1] not in node:
        raise UserError(f"override {key}: no such config field")
      old = node[parts[-1]]
      if isinstance(old, tuple) and isinstance(value, list):
        value = tuple(value)
      if isinstance(old, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
      try:
        node[parts[-1]] = value
      except TypeError as e:
        raise UserError(f"override {key}={value!r}: {e}") from None
  return cfg
