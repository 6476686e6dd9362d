"""Per-scene evaluation records (records/{method}/{scene}.json, see `layout`) and how
their metrics are named and formatted; shared by the table and the report."""

from __future__ import annotations

import json
import os

__all__ = ["METRICS", "LOWER_IS_BETTER", "fmt", "load_records", "method_labels",
           "row_name"]

METRICS = ("fid", "kid", "clip", "psnr", "ssim", "psnr_hole")
LOWER_IS_BETTER = {"fid", "kid"}
_FORMAT = {"fid": "{:.1f}", "kid": "{:.4f}", "clip": "{:.3f}", "psnr": "{:.2f}",
           "ssim": "{:.3f}", "psnr_hole": "{:.2f}"}


def load_records(workdir: str, methods) -> dict:
  """{method: {scene: record}} of every record on disk for `methods` (in that order)."""
  out = {}
  for m in methods:
    folder = os.path.join(workdir, "records", m)
    recs = {}
    if os.path.isdir(folder):
      for name in sorted(os.listdir(folder)):
        if name.endswith(".json"):
          with open(os.path.join(folder, name), encoding="utf-8") as f:
            recs[name[:-len(".json")]] = json.load(f)
    out[m] = recs
  return out


def fmt(metric: str, value) -> str:
  """A metric's value as the tables print it ('n/a' for None)."""
  return "n/a" if value is None else _FORMAT[metric].format(value)


def method_labels(records: dict) -> dict:
  """{method: the `label` its records carry (the runner's `method_label`, e.g. "R0 only
  (geometric)"), else the method's name} of `load_records`' output."""
  out = {}
  for m, recs in records.items():
    labels = [r["label"] for r in recs.values() if r.get("label")]
    out[m] = labels[0] if labels else m
  return out


def row_name(method: str, labels: dict | None) -> str:
  """A table row's name: the method, and its label when that says more."""
  label = (labels or {}).get(method, method)
  return method if label == method else f"{method}: {label}"
