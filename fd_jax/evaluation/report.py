"""report.html of an evaluation workdir: the tables, the plot and every image, one file.

  W/report.html   per-metric tables (methods x angles, best of each column in bold, n per
                  cell), the multi-view consistency tables when the table has them
                  (methods x view pairs: reprojection PSNR, flow EPE), plot.png, and per
                  scene a grid: ground truth and every method
                  (rows) at every angle (columns), each method's PSNR (dB) under its image.
Self-contained: every image is embedded as a data URI (thumbnails `thumb_width` px wide;
the plot at full size), so the file opens from the file system, needs no network and
still shows everything when copied away from W; each thumbnail also links (relative
path) to its full-size PNG in W, which works while the report sits in the workdir.
Ground truth is read from the dataset named in W/scenes.json ("root"; Replica-20 layout,
`fd_jax.data.replica.paths`); a missing file shows as "missing", never breaks the page.
"""

from __future__ import annotations

import base64
import html
import io
import json
import os

from fd_jax.data import writers
from fd_jax.data import replica
from fd_jax.evaluation import layout
from fd_jax.evaluation import records as records_lib

__all__ = ["write_report", "to_html"]

_STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
td .n { color: #888; font-size: 0.75em; display: block; }
.grid td { text-align: center; vertical-align: top; font-size: 0.85em; }
.grid img { display: block; margin: 0 auto 0.2em; }
.missing { color: #b00; }
.metrics { display: flex; flex-wrap: wrap; column-gap: 2em; }
.metrics h3 { margin-bottom: 0.2em; }
"""


def _data_uri(path: str, width: int | None) -> str | None:
  """The image at `path` (optionally shrunk to `width` px) as a data URI, or None."""
  from PIL import Image  # pylint: disable=g-import-not-at-top
  try:
    with Image.open(path) as im:
      im = im.convert("RGB")
      if width and im.width > width:
        im = im.resize((width, max(1, round(im.height * width / im.width))),
                       Image.Resampling.LANCZOS)
      buf = io.BytesIO()
      if width:
        im.save(buf, format="JPEG", quality=88)
        mime = "image/jpeg"
      else:
        im.save(buf, format="PNG")
        mime = "image/png"
  except OSError:
    return None
  return f"data:{mime};base64,{base64.b64encode(buf.getvalue()).decode('ascii')}"


def _metric_tables(table: dict, labels: dict) -> list[str]:
  methods = list(table)
  angles = list(next(iter(table.values())))
  out = []
  for name in records_lib.METRICS:
    lower = name in records_lib.LOWER_IS_BETTER
    best = {}
    for a in angles:
      vals = [table[m][a][name] for m in methods if table[m][a][name] is not None]
      if vals:
        best[a] = min(vals) if lower else max(vals)
    rows = [f"<div><h3>{html.escape(name)} ({'lower' if lower else 'higher'} is better)</h3>",
            "<table class=\"metric\" data-metric=\"" + html.escape(name) + "\"><tr><th>method</th>"
            + "".join(f"<th>{html.escape(a)}°</th>" for a in angles) + "</tr>"]
    for m in methods:
      cells = []
      for a in angles:
        cell = table[m][a]
        v = cell[name]
        text = html.escape(records_lib.fmt(name, v))
        if v is not None and len(methods) > 1 and v == best.get(a):
          text = f"<b>{text}</b>"
        cells.append(f"<td>{text}<span class=\"n\">n={int(cell['n'])}</span></td>")
      rows.append(f"<tr><td>{html.escape(records_lib.row_name(m, labels))}</td>"
                  f"{''.join(cells)}</tr>")
    rows.append("</table></div>")
    out += rows
  return ["<div class=\"metrics\">"] + out + ["</div>"]


def _consistency_tables(consistency: dict, labels: dict) -> list[str]:
  out = ["<h2>Multi-view consistency</h2>",
         "<p>Pairs of consecutive views in angle order. Reprojection PSNR: one view warped "
         "into the other, over the pixels both show and I0 did not (eroded); n = scenes with "
         "such pixels. Flow EPE: forward-backward DIS optical flow end-point error, the "
         "frame border cropped. Means over the scenes.</p>", "<div class=\"metrics\">"]
  for key, title, unit, lower in records_lib.CONSISTENCY_MEASURES:
    columns, rows = records_lib.consistency_rows(consistency, key)
    best = records_lib.best_per_column(rows, columns, lower=lower)
    out += [f"<div><h3>{html.escape(title)} ({unit}, {'lower' if lower else 'higher'} is "
            "better)</h3>", f"<table class=\"consistency\" data-measure=\"{key}\">"
            "<tr><th>method</th>" + "".join(f"<th>{html.escape(c)}</th>" for c in columns)
            + "</tr>"]
    for m, row in rows.items():
      cells = []
      for c in columns:
        v = row.get(c)
        text = html.escape(records_lib.fmt(key, v))
        if v is not None and v == best.get(c):
          text = f"<b>{text}</b>"
        n = (consistency[m]["reprojection"][c]["n"] if key == "reprojection" and c in
             consistency[m]["reprojection"] else consistency[m]["n"])
        cells.append(f"<td>{text}<span class=\"n\">n={int(n)}</span></td>")
      out.append(f"<tr><td>{html.escape(records_lib.row_name(m, labels))}</td>"
                 f"{''.join(cells)}</tr>")
    out.append("</table></div>")
  return out + ["</div>"]


def _figure(uri, link, alt, caption):
  if uri is None:
    return f"<td><span class=\"missing\">missing</span><br>{caption}</td>"
  img = f"<img src=\"{uri}\" alt=\"{html.escape(alt)}\">"
  if link:
    img = f"<a href=\"{html.escape(link)}\">{img}</a>"
  return f"<td>{img}{caption}</td>"


def _scene_grids(workdir, table, records, labels, thumb_width) -> list[str]:
  methods = list(table)
  angles = list(next(iter(table.values())))
  scenes = sorted(set().union(*[set(r) for r in records.values()]), key=lambda s: (len(s), s))
  root = None
  path = os.path.join(workdir, "scenes.json")
  if os.path.isfile(path):
    with open(path, encoding="utf-8") as f:
      root = json.load(f).get("root")
  out = []
  for s in scenes:
    out.append(f"<h3 id=\"scene-{html.escape(s)}\">scene {html.escape(s)}</h3>")
    out.append("<table class=\"grid\"><tr><th></th>"
               + "".join(f"<th>{html.escape(a)}°</th>" for a in angles) + "</tr>")
    row = ["<tr><td>ground truth</td>"]
    for a in angles:
      gt = replica.paths(root, s)["gt"].get(float(a)) if root else None
      uri = _data_uri(gt, thumb_width) if gt and os.path.isfile(gt) else None
      link = os.path.relpath(gt, workdir) if uri else None
      row.append(_figure(uri, link, f"ground truth {s} {a}", "&nbsp;"))
    out.append("".join(row) + "</tr>")
    for m in methods:
      row = [f"<tr><td>{html.escape(records_lib.row_name(m, labels))}</td>"]
      for a in angles:
        p = layout.result_path(workdir, m, float(a), s)
        uri = _data_uri(p, thumb_width) if os.path.isfile(p) else None
        entry = records.get(m, {}).get(s, {}).get("angles", {}).get(a, {})
        psnr = entry.get("psnr")
        caption = "PSNR n/a" if psnr is None else f"PSNR {psnr:.2f} dB"
        row.append(_figure(uri, os.path.relpath(p, workdir) if uri else None,
                           f"{m} {s} {a}", caption))
      out.append("".join(row) + "</tr>")
    out.append("</table>")
  return out


def to_html(workdir: str, table: dict, *, extractor: str | None = "inception_fid",
            thumb_width: int = 192) -> str:
  """The report page of `table` (from `fd_jax.evaluation.table.assemble`) over `workdir`."""
  consistency = table.get(records_lib.CONSISTENCY)
  table = records_lib.angle_table(table)
  methods = list(table)
  records = records_lib.load_records(workdir, methods)
  labels = records_lib.method_labels(records)
  names = ", ".join(records_lib.row_name(m, labels) for m in methods)
  angles = list(next(iter(table.values())))
  ns = sorted({table[m][a]["n"] for m in methods for a in angles})
  parts = ["<!DOCTYPE html>", "<html><head><meta charset=\"utf-8\">",
           "<title>fd_jax evaluation report</title>", f"<style>{_STYLE}</style>",
           "</head><body>", "<h1>Evaluation report</h1>",
           f"<p>Methods: {html.escape(names)}. Scenes per cell: n = "
           f"{', '.join(str(n) for n in ns)}. FID/KID features: "
           f"{html.escape(extractor or 'none')}. With n of a few tens FID is biased upward; "
           "compare rows of the same n, and read KID beside it.</p>",
           "<h2>Per-angle tables</h2>"]
  parts += _metric_tables(table, labels)
  if consistency:
    parts += _consistency_tables(consistency, labels)
  plot = os.path.join(workdir, "plot.png")
  if os.path.isfile(plot):
    parts += ["<h2>Plot</h2>",
              f"<p><img id=\"plot\" src=\"{_data_uri(plot, None)}\" alt=\"metrics against "
              "angle\"></p>"]
  parts.append("<h2>Images</h2>")
  parts += _scene_grids(workdir, table, records, labels, thumb_width)
  parts.append("</body></html>")
  return "\n".join(parts) + "\n"


def write_report(workdir: str, table: dict, *, extractor: str | None = "inception_fid") -> str:
  """Writes W/report.html (see the module doc); returns its path."""
  path = os.path.join(workdir, "report.html")
  text = to_html(workdir, table, extractor=extractor)
  with writers.atomic_write(path, "w") as f:
    f.write(text)
  return path
