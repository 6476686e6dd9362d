"""The path protocol's table: records (`path_protocol`) -> table.json, table.md, report.html.

  table = {"protocol": "paths",
           "paths": {path: {"spec": "forward:0.5:2", "views": [pose keys in path order],
                            "methods": {method: {key: {"fid", "kid", "kid_std", "clip",
                                                       "psnr", "ssim", "psnr_hole", "n"}}}}},
           "consistency": {path: {method: {"n", "pairs", "reprojection", "flow_epe"}}}}
Cells are as the yaw protocol's (`fd_jax.evaluation.table`): FID/KID between a method's
images and the ground truth at that view over the n scenes (None with n < 2 or without
features), means over the scenes of PSNR, SSIM and CLIP, PSNR-hole over the scenes whose
view has a hole (pixels R0 does not cover). The consistency of a path is
`table.assemble_consistency` of its records (pairs "0/key1", "key1/key2", ... along the
path, I0's view first). A value that cannot be computed is None, never NaN.
table.md and report.html hold one block per path: a methods x views table per metric
(best of each column in bold), then its consistency tables (methods x pairs).
"""

from __future__ import annotations

import html
import json
import os

import numpy as np

from fd_jax.data import replica, writers
from fd_jax.errors import UserError
from fd_jax.evaluation import layout, path_protocol
from fd_jax.evaluation import report
from fd_jax.evaluation import table as eval_table
from fd_jax.evaluation.records import (CONSISTENCY, CONSISTENCY_MEASURES, LOWER_IS_BETTER,
                                       METRICS, best_per_column, consistency_rows, fmt,
                                       load_records, method_labels, row_name)

__all__ = ["assemble", "to_markdown", "to_html", "write_table"]


def _features(workdir, extractor, method, scenes, views):
  """Features [scenes, views, d] in the order of `views`; None if a file is missing or
  holds other views."""
  rows = []
  for s in scenes:
    path = layout.feature_path(workdir, extractor, method, s)
    if not os.path.isfile(path):
      return None
    with np.load(path) as z:
      have = [str(v) for v in z["views"]] if "views" in z else []
      if any(v not in have for v in views):
        return None
      rows.append(z["features"][[have.index(v) for v in views]])
  return np.stack(rows)


def assemble(workdir: str, methods, paths, *, extractor: str | None = "inception_fid",
             allow_partial: bool = False) -> dict:
  """The table (module doc) of the records and features under `workdir` for `paths`
  (`path_protocol.EvalPath`s); every method needs a record of every scene of
  W/scenes.json unless `allow_partial`."""
  records = load_records(workdir, methods)
  scenes = set().union(*[set(r) for r in records.values()])
  scenes = sorted(scenes | set(eval_table.expected_scenes(workdir) or ()),
                  key=lambda s: (len(s), s))
  if not scenes:
    raise UserError(f"no records under {os.path.join(workdir, 'records')} for methods "
                    f"{', '.join(methods)}; run experiments/evaluate.py first")
  for m, recs in records.items():
    missing = [s for s in scenes if s not in recs]
    if missing and not allow_partial:
      raise UserError(f"method {m} has no record for scene(s) {', '.join(missing)} (a shard "
                      "not run or not finished?); rerun those shards or pass --allow_partial")
    wrong = [s for s, r in recs.items() if "paths" not in r]
    if wrong:
      raise UserError(f"records/{m}/{wrong[0]}.json is a yaw-protocol record; evaluate the "
                      "paths in a workdir of their own")
  views = path_protocol.view_names(paths)
  out = {"protocol": "paths", "paths": {}, CONSISTENCY: {}}
  for p in paths:
    keys = [pose.key for pose in p.poses]
    entry = {"spec": p.spec, "views": keys, "methods": {}}
    for m, recs in records.items():
      have = [s for s in scenes if s in recs and p.name in recs[s]["paths"]]
      fake = real = None
      if extractor and len(have) >= 2:
        mine = [v for v in views if v.startswith(p.name + "/")]
        fake = _features(workdir, extractor, m, have, mine)
        real = _features(workdir, extractor, "_gt", have, mine)
      cells = {}
      for i, k in enumerate(keys):
        rows = [recs[s]["paths"][p.name]["views"][k] for s in have]
        cells[k] = eval_table.view_cell(rows, None if fake is None or real is None else
                                        (real[:, i], fake[:, i]))
      entry["methods"][m] = cells
    out["paths"][p.name] = entry
    per_path = {m: {s: {CONSISTENCY: r["paths"][p.name].get(CONSISTENCY)}
                    for s, r in recs.items() if p.name in r["paths"]}
                for m, recs in records.items()}
    consistency = eval_table.assemble_consistency(per_path, scenes)
    if consistency:
      out[CONSISTENCY][p.name] = consistency
  if not out[CONSISTENCY]:
    del out[CONSISTENCY]
  return out


def _best(cells_by_method, keys, name):
  lower = name in LOWER_IS_BETTER
  rows = {m: {k: cells[k][name] for k in keys} for m, cells in cells_by_method.items()}
  return best_per_column(rows, keys, lower=lower)


def to_markdown(table: dict, *, extractor: str | None = "inception_fid",
                labels: dict | None = None) -> str:
  """One block per path: a methods x views table per metric, then its consistency."""
  lines = [f"Path protocol: the views of each path are its steps (poses in I0's frame, "
           f"keyed by `Pose.key`). FID/KID features: {extractor or 'none'}; n scenes per "
           "cell (FID is biased upward at small n: compare rows of the same n, read KID "
           "beside it)."]
  for name, entry in table["paths"].items():
    keys, methods = entry["views"], entry["methods"]
    ns = sorted({c["n"] for cells in methods.values() for c in cells.values()})
    lines += ["", f"### path `{name}` (`{entry['spec']}`; n = "
              f"{', '.join(str(n) for n in ns)})", "",
              "Views: " + ", ".join(f"{i} = `{k}`" for i, k in enumerate(keys, start=1))]
    for metric in METRICS:
      best = _best(methods, keys, metric)
      lines += ["", f"**{metric}** ({'lower' if metric in LOWER_IS_BETTER else 'higher'} "
                "is better)", "", "| method | " + " | ".join(
                    f"step {i}" for i in range(1, len(keys) + 1)) + " |",
                "| --- |" + " ---: |" * len(keys)]
      for m, cells in methods.items():
        row = []
        for k in keys:
          v = cells[k][metric]
          text = fmt(metric, v)
          row.append(f"**{text}**" if v is not None and v == best.get(k) else text)
        lines.append(f"| {row_name(m, labels)} | " + " | ".join(row) + " |")
    consistency = table.get(CONSISTENCY, {}).get(name)
    if consistency:
      lines += eval_table.consistency_markdown(
          consistency, labels,
          intro="Consistency along the path (I0's view `0` first, consecutive pairs): "
                "reprojection PSNR over the pixels both views show and I0 did not "
                "(eroded), forward-backward DIS flow EPE (border cropped). Means over the "
                "scenes.")
  return "\n".join(lines) + "\n"


def _html_table(columns, rows, best, metric, ns) -> list[str]:
  out = ["<table><tr><th>method</th>" + "".join(f"<th>{html.escape(c)}</th>" for c in columns)
         + "</tr>"]
  for m, row in rows.items():
    cells = []
    for c in columns:
      v = row.get(c)
      text = html.escape(fmt(metric, v))
      if v is not None and v == best.get(c):
        text = f"<b>{text}</b>"
      cells.append(f"<td>{text}<span class=\"n\">n={ns[m].get(c, '')}</span></td>")
    out.append(f"<tr><td>{html.escape(m)}</td>{''.join(cells)}</tr>")
  return out + ["</table>"]


def to_html(workdir: str, table: dict, *, extractor: str | None = "inception_fid",
            thumb_width: int = 192) -> str:
  """report.html of the path protocol: per path the tables and, per scene, the ground
  truth and every method at every view (PSNR under each image)."""
  methods = list(next(iter(table["paths"].values()))["methods"])
  records = load_records(workdir, methods)
  labels = method_labels(records)
  root = None
  if os.path.isfile(os.path.join(workdir, "scenes.json")):
    with open(os.path.join(workdir, "scenes.json"), encoding="utf-8") as f:
      root = json.load(f).get("root")
  parts = ["<!DOCTYPE html>", "<html><head><meta charset=\"utf-8\">",
           "<title>fd_jax path evaluation report</title>",
           f"<style>{report._STYLE}</style>",  # pylint: disable=protected-access
           "</head><body>", "<h1>Evaluation report: camera paths</h1>",
           f"<p>Methods: {html.escape(', '.join(row_name(m, labels) for m in methods))}. "
           f"FID/KID features: {html.escape(extractor or 'none')}. The views of a path are "
           "its steps (poses in I0's frame).</p>"]
  for name, entry in table["paths"].items():
    keys, cells = entry["views"], entry["methods"]
    parts += [f"<h2 id=\"path-{html.escape(name)}\">path {html.escape(name)} "
              f"({html.escape(entry['spec'])})</h2>", "<div class=\"metrics\">"]
    for metric in METRICS:
      rows = {row_name(m, labels): {k: c[k][metric] for k in keys} for m, c in cells.items()}
      ns = {row_name(m, labels): {k: c[k]["n"] for k in keys} for m, c in cells.items()}
      best = best_per_column(rows, keys, lower=metric in LOWER_IS_BETTER)
      parts += [f"<div><h3>{html.escape(metric)}</h3>"] + _html_table(
          keys, rows, best, metric, ns) + ["</div>"]
    consistency = table.get(CONSISTENCY, {}).get(name) or {}
    for key, title, unit, lower in CONSISTENCY_MEASURES if consistency else ():
      columns, rows = consistency_rows(consistency, key)
      rows = {row_name(m, labels): r for m, r in rows.items()}
      ns = {row_name(m, labels): {c: (e["reprojection"][c]["n"] if key == "reprojection"
                                      and c in e["reprojection"] else e["n"])
                                  for c in columns} for m, e in consistency.items()}
      best = best_per_column(rows, columns, lower=lower)
      parts += [f"<div><h3>consistency: {html.escape(title)} ({unit})</h3>"] + _html_table(
          columns, rows, best, key, ns) + ["</div>"]
    parts.append("</div>")
    scenes = sorted(set().union(*[set(r) for r in records.values()]),
                    key=lambda s: (len(s), s))
    for s in scenes:
      parts.append(f"<h3>scene {html.escape(s)}</h3><table class=\"grid\"><tr><th></th>"
                   + "".join(f"<th>{html.escape(k)}</th>" for k in keys) + "</tr>")
      row = ["<tr><td>ground truth</td>"]
      for k in keys:
        gt = replica.pose_truth_path(root, k, s) if root else None
        uri = report._data_uri(gt, thumb_width) if gt and os.path.isfile(gt) else None  # pylint: disable=protected-access
        row.append(report._figure(uri, os.path.relpath(gt, workdir) if uri else None,  # pylint: disable=protected-access
                                  f"ground truth {s} {k}", "&nbsp;"))
      parts.append("".join(row) + "</tr>")
      for m in methods:
        row = [f"<tr><td>{html.escape(row_name(m, labels))}</td>"]
        for k in keys:
          p = layout.view_result_path(workdir, m, name, k, s)
          uri = report._data_uri(p, thumb_width) if os.path.isfile(p) else None  # pylint: disable=protected-access
          psnr = (records.get(m, {}).get(s, {}).get("paths", {}).get(name, {})
                  .get("views", {}).get(k, {}).get("psnr"))
          caption = "PSNR n/a" if psnr is None else f"PSNR {psnr:.2f} dB"
          row.append(report._figure(uri, os.path.relpath(p, workdir) if uri else None,  # pylint: disable=protected-access
                                    f"{m} {s} {k}", caption))
        parts.append("".join(row) + "</tr>")
      parts.append("</table>")
  parts.append("</body></html>")
  return "\n".join(parts) + "\n"


def write_table(workdir: str, table: dict, *, extractor: str | None = "inception_fid") -> None:
  """table.json, table.md and report.html in `workdir` (no plot: a path has no axis)."""
  writers.save_json(os.path.join(workdir, "table.json"), table)
  methods = list(next(iter(table["paths"].values()))["methods"])
  labels = method_labels(load_records(workdir, methods))
  with writers.atomic_write(os.path.join(workdir, "table.md"), "w") as f:
    f.write(to_markdown(table, extractor=extractor, labels=labels))
  with writers.atomic_write(os.path.join(workdir, "report.html"), "w") as f:
    f.write(to_html(workdir, table, extractor=extractor))
