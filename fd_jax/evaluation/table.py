"""The evaluation table: per-scene records (fd_jax.evaluation.runner) -> table.json, table.md,
plot.png and report.html (`fd_jax.evaluation.report`: the tables, the plot and every image).

  table[method][angle] = {"fid", "kid", "kid_std", "clip", "psnr", "ssim", "psnr_hole",
                          "n"}   (angle keys '-30', '+10', ...)
  fid / kid: between the method's images and the ground truth over the n scenes at
             that angle (features of `extractor`; None without features or with n < 2);
  clip:      mean CLIP score over the scenes (None when no CLIP model was configured:
             the markdown says n/a, never a number);
  psnr, ssim: means over the scenes; psnr_hole: mean over the scenes whose view has a
             hole (pixels the input-only scene R0 does not cover).
With n of a few tens FID is biased upward (its bias falls like 1/n) and only
comparable between rows of the same n: KID, unbiased, is given beside it.

When records hold a `consistency` (`fd_jax.evaluation.view_consistency`), the table has
one more top-level key, `consistency` (no method may take that name):

  table["consistency"][method] = {
      "n": scenes with a consistency, "pairs": [pair keys, '-30/-20', ...],
      "reprojection": {pair: {"psnr": mean over the scenes with pixels to count (dB),
                              "n": those scenes, "pixels": mean count over all n}},
      "flow_epe": {pair: mean over the scenes (px), "mean": mean of the scenes' means}}
Methods whose records have none (older runs) are left out; without any the key is absent.
A value that cannot be computed is None, never NaN.
"""

from __future__ import annotations

import json
import os

import numpy as np

from fd_jax.data import writers
from fd_jax.errors import UserError
from fd_jax.evaluation import distribution_metrics as dm
from fd_jax.evaluation import layout
from fd_jax.evaluation import report
from fd_jax.evaluation.records import (CONSISTENCY, CONSISTENCY_MEASURES, LOWER_IS_BETTER,
                                       METRICS, angle_table, best_per_column,
                                       consistency_rows, fmt,
                                       load_records, method_labels, row_name)

__all__ = ["METRICS", "CONSISTENCY", "load_records", "expected_scenes", "assemble",
           "assemble_consistency", "consistency_markdown", "view_cell", "write_table",
           "to_markdown", "plot"]

def _features(workdir, extractor, method, scenes):
  """Features [scenes, angles, d] of a method (or '_gt'); None if a file is missing."""
  rows = []
  for s in scenes:
    path = layout.feature_path(workdir, extractor, method, s)
    if not os.path.isfile(path):
      return None
    with np.load(path) as z:
      rows.append(z["features"])
  return np.stack(rows)


def _mean(values):
  values = [v for v in values if v is not None and np.isfinite(v)]
  return float(np.mean(values)) if values else None


def expected_scenes(workdir: str) -> list[str] | None:
  """The scene list the evaluation's shards wrote to W/scenes.json (None if absent)."""
  path = os.path.join(workdir, "scenes.json")
  if not os.path.isfile(path):
    return None
  with open(path, encoding="utf-8") as f:
    return [str(s) for s in json.load(f)["scenes"]]



def view_cell(rows: list[dict], features=None) -> dict:
  """One view's table cell: the scenes' record entries `rows` averaged (psnr, ssim,
  psnr_hole, clip), `n`, and FID / KID from `features` = (real [scenes, d], fake [scenes,
  d]) or None."""
  cell = {name: _mean([r.get(name) for r in rows]) for name in ("psnr", "ssim", "psnr_hole")}
  cell["clip"] = _mean([r.get("clip") for r in rows])
  cell["fid"] = cell["kid"] = cell["kid_std"] = None
  cell["n"] = len(rows)
  if features is not None:
    real, fake = features
    cell["fid"] = dm.frechet_distance_features(real, fake)
    cell["kid"], cell["kid_std"] = dm.kid(real, fake)
  return cell

def assemble(workdir: str, methods, angles, *, extractor: str | None = "inception_fid",
             allow_partial: bool = False) -> dict:
  """The table of the records and features under `workdir` (see the module doc).

  Every method must have a record for every scene of W/scenes.json (all shards' scenes)
  and for the same scenes, unless `allow_partial` (then each method is scored on the
  scenes it has, and n says how many).
  """
  records = load_records(workdir, methods)
  all_scenes = set().union(*[set(r) for r in records.values()])
  all_scenes = sorted(all_scenes | set(expected_scenes(workdir) or ()), key=lambda s: (len(s), s))
  if not all_scenes:
    raise UserError(f"no records under {os.path.join(workdir, 'records')} for methods "
                    f"{', '.join(methods)}; run experiments/evaluate.py first")
  if not allow_partial:
    for m, recs in records.items():
      missing = [s for s in all_scenes if s not in recs]
      if missing:
        raise UserError(f"method {m} has no record for scene(s) {', '.join(missing)} "
                        "(a shard not run or not finished?); rerun those shards or pass "
                        "--allow_partial")
  table = {}
  for m, recs in records.items():
    scenes = [s for s in all_scenes if s in recs]
    fake = real = None
    if extractor and len(scenes) >= 2:
      fake = _features(workdir, extractor, m, scenes)
      real = _features(workdir, extractor, "_gt", scenes)
    table[m] = {}
    for i, a in enumerate(angles):
      k = layout.angle_key(a)
      rows = [recs[s]["angles"][k] for s in scenes if k in recs[s]["angles"]]
      table[m][k] = view_cell(rows, None if fake is None or real is None else
                              (real[:, i], fake[:, i]))
  consistency = assemble_consistency(records, all_scenes)
  if consistency:
    table[CONSISTENCY] = consistency
  return table


def assemble_consistency(records: dict, scenes) -> dict:
  """table["consistency"] (module doc) of `load_records`' output over `scenes`."""
  out = {}
  for m, recs in records.items():
    got = [recs[s][CONSISTENCY] for s in scenes if s in recs and recs[s].get(CONSISTENCY)]
    if not got:
      continue
    pairs = []
    for g in got:
      pairs += [p for p in g["pairs"] if p not in pairs]
    reprojection = {}
    for p in pairs:
      cells = [g["reprojection"][p] for g in got if p in g["reprojection"]]
      psnrs = [c["psnr"] for c in cells if c["psnr"] is not None]
      reprojection[p] = {"psnr": _mean(psnrs), "n": len(psnrs),
                         "pixels": _mean([c["pixels"] for c in cells])}
    flow = {p: _mean([g["flow_epe"].get(p) for g in got]) for p in pairs}
    flow["mean"] = _mean([g["flow_epe"]["mean"] for g in got])
    out[m] = {"n": len(got), "pairs": pairs, "reprojection": reprojection, "flow_epe": flow}
  return out


_CONSISTENCY_INTRO = ("Multi-view consistency (pairs of consecutive views in angle order): "
                      "reprojection PSNR of one view warped into the other over the pixels "
                      "both show and I0 did not (eroded), and the forward-backward DIS flow "
                      "EPE (frame border `consistency.border_px` cropped). Means over the "
                      "scenes.")


def consistency_markdown(consistency: dict, labels, intro: str = _CONSISTENCY_INTRO) -> list[str]:
  """Markdown lines of a `consistency` table section (one table per measure, the best per
  pair in bold), after a paragraph `intro`."""
  lines = ["", intro]
  for key, title, unit, lower in CONSISTENCY_MEASURES:
    columns, rows = consistency_rows(consistency, key)
    best = best_per_column(rows, columns, lower=lower)
    lines += ["", f"**consistency: {title}** ({unit}, {'lower' if lower else 'higher'} is "
              "better)", "", "| method | " + " | ".join(columns) + " |",
              "| --- |" + " ---: |" * len(columns)]
    for m, row in rows.items():
      cells = []
      for c in columns:
        v = row.get(c)
        text = fmt(key, v)
        cells.append(f"**{text}**" if v is not None and v == best.get(c) else text)
      lines.append(f"| {row_name(m, labels)} | " + " | ".join(cells) + " |")
  return lines


def to_markdown(table: dict, *, extractor: str | None = "inception_fid",
                labels: dict | None = None) -> str:
  """The paper's Table 1 layout (methods as rows, angles as column groups) + one table
  per metric (methods x angles, the best value of each column in bold), then the
  consistency tables when the table has them. `labels` ({method: label},
  `records.method_labels`) name the rows beside the methods."""
  consistency = table.get(CONSISTENCY)
  table = angle_table(table)
  methods = list(table)
  angles = list(next(iter(table.values())))
  n = {table[m][a]["n"] for m in methods for a in angles}
  lines = [f"Scenes per cell: n = {', '.join(str(x) for x in sorted(n))}. FID/KID features: "
           f"{extractor or 'none'}. With n of a few tens FID is biased upward; compare rows "
           "of the same n, and read KID beside it.", ""]
  head = ["method"] + [f"{a}° {name.upper() if name != 'psnr_hole' else 'PSNR-hole'}"
                       for a in angles for name in METRICS]
  lines.append("| " + " | ".join(head) + " |")
  lines.append("| --- |" + " ---: |" * (len(head) - 1))
  for m in methods:
    cells = [fmt(name, table[m][a][name]) for a in angles for name in METRICS]
    lines.append(f"| {row_name(m, labels)} | " + " | ".join(cells) + " |")
  for name in METRICS:
    better = "lower" if name in LOWER_IS_BETTER else "higher"
    lines += ["", f"**{name}** ({better} is better)", "",
              "| method | " + " | ".join(f"{a}°" for a in angles) + " |",
              "| --- |" + " ---: |" * len(angles)]
    best = {}
    for a in angles:
      vals = [table[m][a][name] for m in methods if table[m][a][name] is not None]
      if vals:
        best[a] = min(vals) if name in LOWER_IS_BETTER else max(vals)
    for m in methods:
      cells = []
      for a in angles:
        v = table[m][a][name]
        s = fmt(name, v)
        cells.append(f"**{s}**" if v is not None and len(methods) > 1 and v == best.get(a) else s)
      lines.append(f"| {row_name(m, labels)} | " + " | ".join(cells) + " |")
  if consistency:
    lines += consistency_markdown(consistency, labels)
  return "\n".join(lines) + "\n"


# A colour-blind-safe palette (Okabe-Ito), cycled.
_COLOURS = [(0, 114, 178), (213, 94, 0), (0, 158, 115), (204, 121, 167), (230, 159, 0),
            (86, 180, 233), (0, 0, 0), (240, 228, 66)]


def plot(table: dict, path: str, *, labels: dict | None = None) -> None:
  """Each metric against angle (2 x 3 panels), one line per method, as a PNG (the legend
  names the rows as `to_markdown` does)."""
  from PIL import Image, ImageDraw  # pylint: disable=g-import-not-at-top
  table = angle_table(table)
  methods = list(table)
  angles = list(next(iter(table.values())))
  xs = [float(a) for a in angles]
  pw, ph, pad = 360, 250, 48
  legend_h = 22 * ((len(methods) + 2) // 3) + 10
  img = Image.new("RGB", (3 * pw, 2 * ph + legend_h), "white")
  d = ImageDraw.Draw(img)
  for idx, name in enumerate(METRICS):
    ox, oy = (idx % 3) * pw, (idx // 3) * ph
    x0, x1, y0, y1 = ox + pad, ox + pw - 14, oy + 26, oy + ph - 34
    d.rectangle([x0, y0, x1, y1], outline=(120, 120, 120))
    better = "lower" if name in LOWER_IS_BETTER else "higher"
    d.text((x0, oy + 8), f"{name} ({better} is better)", fill="black")
    vals = [table[m][a][name] for m in methods for a in angles if table[m][a][name] is not None]
    if not vals:
      d.text((x0 + 10, (y0 + y1) // 2), "n/a", fill="black")
      continue
    lo, hi = min(vals), max(vals)
    if hi - lo < 1e-9:
      lo, hi = lo - 0.5, hi + 0.5
    lo, hi = lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo)
    sx = lambda x: x0 + (x - min(xs)) / max(max(xs) - min(xs), 1e-9) * (x1 - x0)
    sy = lambda y: y1 - (y - lo) / (hi - lo) * (y1 - y0)
    for t in np.linspace(lo, hi, 4):
      d.line([x0 - 3, sy(t), x0, sy(t)], fill="black")
      d.text((ox + 2, sy(t) - 6), f"{t:.3g}", fill="black")
    for x, a in zip(xs, angles):
      d.line([sx(x), y1, sx(x), y1 + 3], fill="black")
      d.text((sx(x) - 9, y1 + 6), f"{a}", fill="black")
    for j, m in enumerate(methods):
      colour = _COLOURS[j % len(_COLOURS)]
      pts = [(sx(x), sy(table[m][a][name])) for x, a in zip(xs, angles)
             if table[m][a][name] is not None]
      if len(pts) > 1:
        d.line(pts, fill=colour, width=2)
      for px, py in pts:
        d.ellipse([px - 3, py - 3, px + 3, py + 3], fill=colour)
  d.text((pad, 2 * ph - 16), "yaw angle (degrees)", fill="black")
  for j, m in enumerate(methods):
    lx, ly = 20 + (j % 3) * pw, 2 * ph + 6 + 22 * (j // 3)
    colour = _COLOURS[j % len(_COLOURS)]
    d.line([lx, ly + 7, lx + 24, ly + 7], fill=colour, width=3)
    d.text((lx + 30, ly), row_name(m, labels), fill="black")
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  with writers.atomic_write(path) as f:
    img.save(f, format="PNG")


def write_table(workdir: str, table: dict, *, extractor: str | None = "inception_fid") -> None:
  """table.json, table.md, plot.png and report.html in `workdir`."""
  writers.save_json(os.path.join(workdir, "table.json"), table)
  labels = method_labels(load_records(workdir, list(angle_table(table))))
  with writers.atomic_write(os.path.join(workdir, "table.md"), "w") as f:
    f.write(to_markdown(table, extractor=extractor, labels=labels))
  plot(table, os.path.join(workdir, "plot.png"), labels=labels)
  report.write_report(workdir, table, extractor=extractor)
