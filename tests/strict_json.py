"""Strict JSON checks of a run's or an evaluation's folder (no NaN / Infinity)."""

from __future__ import annotations

import glob
import json
import os


def load_strict(path):
  """json.load that refuses NaN, Infinity and -Infinity."""
  def refuse(name):
    raise ValueError(f"{path}: non-standard JSON constant {name}")
  with open(path, encoding="utf-8") as f:
    return json.loads(f.read(), parse_constant=refuse)


def all_json(folder) -> dict:
  """Every *.json (dot files included) under `folder`, strictly parsed, by relative path."""
  paths = sorted(glob.glob(os.path.join(folder, "**", "*.json"), recursive=True)
                 + glob.glob(os.path.join(folder, "**", ".*.json"), recursive=True))
  assert paths, f"no JSON under {folder}"
  return {os.path.relpath(p, folder): load_strict(p) for p in paths}


def numbers(obj):
  """Every float of a parsed JSON document."""
  if isinstance(obj, dict):
    for v in obj.values():
      yield from numbers(v)
  elif isinstance(obj, list):
    for v in obj:
      yield from numbers(v)
  elif isinstance(obj, float):
    yield obj
