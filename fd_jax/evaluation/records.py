"""Per-scene evaluation records (records/{method}/{scene}.json, see `layout`) and how
their metrics are named and formatted; shared by the table and the report.

A table (`fd_jax.evaluation.table.assemble`) is {method: {angle: cell}} plus, when any
record holds one, the multi-view consistency under the key `CONSISTENCY` ('consistency',
never a method's name): `angle_table` is the table without it.
"""

from __future__ import annotations

import json
import os

__all__ = ["METRICS", "LOWER_IS_BETTER", "CONSISTENCY", "CONSISTENCY_MEASURES", "fmt",
           "load_records", "method_labels", "row_name", "angle_table", "best_per_column",
           "consistency_rows"]

METRICS = ("fid", "kid", "clip", "psnr", "ssim", "psnr_hole")
LOWER_IS_BETTER = {"fid", "kid"}
CONSISTENCY = "consistency"
# The consistency measures of a table: (key, title, unit, lower is better).
CONSISTENCY_MEASURES = (("reprojection", "reprojection PSNR", "dB", False),
                        ("flow_epe", "flow EPE", "px", True))
_FORMAT = {"fid": "{:.1f}", "kid": "{:.4f}", "clip": "{:.3f}", "psnr": "{:.2f}",
           "ssim": "{:.3f}", "psnr_hole": "{:.2f}", "reprojection": "{:.2f}",
           "flow_epe": "{:.3f}"}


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


def angle_table(table: dict) -> dict:
  """{method: {angle: cell}}: `table` without its `CONSISTENCY` entry."""
  return {m: cells for m, cells in table.items() if m != CONSISTENCY}


def best_per_column(rows: dict, columns, *, lower: bool) -> dict:
  """{column: the best value of `rows` ({row: {column: value or None}}) in it}; columns
  without a value, and every column of a single row, are left out (nothing to bold)."""
  best = {}
  if len(rows) < 2:
    return best
  for c in columns:
    vals = [r[c] for r in rows.values() if r.get(c) is not None]
    if vals:
      best[c] = min(vals) if lower else max(vals)
  return best


def consistency_rows(consistency: dict, key: str) -> tuple[list[str], dict]:
  """(columns, {method: {column: value}}) of one consistency measure: the pairs (and the
  flow's mean)."""
  columns = []
  for entry in consistency.values():
    columns += [p for p in entry["pairs"] if p not in columns]
  rows = {}
  for m, entry in consistency.items():
    if key == "reprojection":
      rows[m] = {p: entry["reprojection"][p]["psnr"] for p in entry["pairs"]}
    else:
      rows[m] = dict(entry["flow_epe"])
  if key == "flow_epe":
    columns.append("mean")
  return columns, rows
