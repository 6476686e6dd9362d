"""report.html: tables with the best in bold and n, the plot, the image grids; in Chromium."""

import base64
import json
import io
import os
import re

import numpy as np
import pytest
from PIL import Image

from fd_jax.data import writers
from fd_jax.data import replica
from fd_jax.evaluation import layout
from fd_jax.evaluation import table as eval_table

import browser

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ANGLES = [-10.0, 20.0]
SCENES = ("1", "2")


def _evaluation(tmp_path):
  """An evaluation workdir as the runner writes it (records, results, scenes.json) and a
  Replica-layout dataset with the ground truth; method a is better than b."""
  w, data = str(tmp_path / "eval"), str(tmp_path / "data")
  rng = np.random.default_rng(0)
  for s in SCENES:
    for i, a in enumerate(ANGLES):
      truth = rng.uniform(size=(24, 40, 3)).astype(np.float32)
      gt = replica.paths(data, s)["gt"][a]
      os.makedirs(os.path.dirname(gt), exist_ok=True)
      Image.fromarray(writers.to_uint8(truth)).save(gt, quality=95)
      for m, noise in (("a", 0.02), ("b", 0.2)):
        image = np.clip(truth + rng.normal(scale=noise, size=truth.shape), 0, 1)
        writers.save_png(layout.result_path(w, m, a, s), image)
    for m, base in (("a", 30.0), ("b", 15.0)):
      rec = {"angles": {layout.angle_key(a): {
          "psnr": base + i + int(s), "ssim": 0.9 - 0.1 * (m == "b"), "psnr_hole": None,
          "hole_fraction": 0.0, "clip": None} for i, a in enumerate(ANGLES)}}
      writers.save_json(layout.record_path(w, m, s), rec)
  writers.save_json(os.path.join(w, "scenes.json"), {"root": data, "scenes": list(SCENES)})
  table = eval_table.assemble(w, ["a", "b"], ANGLES, extractor=None)
  eval_table.write_table(w, table, extractor=None)
  return w, data


def _decode(uri):
  head, b64 = uri.split(",", 1)
  assert head in ("data:image/png;base64", "data:image/jpeg;base64")
  return Image.open(io.BytesIO(base64.b64decode(b64)))


def test_write_table_writes_a_self_contained_report(tmp_path):
  w, _ = _evaluation(tmp_path)
  text = open(os.path.join(w, "report.html"), encoding="utf-8").read()
  # Best in bold: a's PSNR at -10 is the mean over scenes 1, 2 of 30 + s = 31.5.
  psnr = text.split('data-metric="psnr"')[1].split("</table>")[0]
  assert "<b>31.50</b><span class=\"n\">n=2</span>" in psnr
  assert "<b>" not in psnr.split("<td>b</td>")[1]  # b is never best
  assert text.count("n=2") == len(eval_table.METRICS) * 2 * len(ANGLES)
  srcs = re.findall(r'<img[^>]* src="([^"]+)"', text)
  # Plot + per scene (ground truth + 2 methods) x 2 angles, all embedded.
  assert len(srcs) == 1 + len(SCENES) * 3 * len(ANGLES)
  assert all(s.startswith("data:image/") for s in srcs)
  plot = _decode(srcs[0])
  assert plot.size == Image.open(os.path.join(w, "plot.png")).size
  for s in srcs[1:]:
    assert _decode(s).size == (40, 24)  # smaller than thumb_width: kept as is
  assert "PSNR 31.00 dB" in text and "PSNR 16.00 dB" in text  # a, b at -10 on scene 1
  links = re.findall(r'<a href="([^"]+)"', text)
  assert links and all(os.path.isfile(os.path.join(w, link)) for link in links)
  assert "http://" not in text and "https://" not in text


def test_report_names_missing_images(tmp_path):
  w, data = _evaluation(tmp_path)
  os.remove(layout.result_path(w, "b", 20.0, "2"))
  os.remove(replica.paths(data, "1")["gt"][-10.0])
  table = eval_table.assemble(w, ["a", "b"], ANGLES, extractor=None)
  eval_table.write_table(w, table, extractor=None)
  text = open(os.path.join(w, "report.html"), encoding="utf-8").read()
  assert text.count('class="missing"') == 2


@pytest.mark.slow
def test_report_loads_in_chromium_with_every_image(tmp_path):
  why = browser.missing()
  if why:
    pytest.skip(f"browser tests need {why}")
  w, _ = _evaluation(tmp_path)
  url = "file://" + os.path.abspath(os.path.join(w, "report.html"))
  with browser.session((1000, 800)) as s:
    s.goto(url)
    s.wait_for("Array.from(document.images).every(i => i.complete)")
    state = s.page.evaluate("Array.from(document.images).map(i => [i.naturalWidth, "
                            "i.naturalHeight])")
    assert len(state) == 1 + len(SCENES) * 3 * len(ANGLES)
    assert all(wd > 0 and ht > 0 for wd, ht in state), state
    assert s.page.locator("table.metric").count() == len(eval_table.METRICS)
    assert not s.errors, s.errors
    if os.environ.get("FD_JAX_WRITE_DOCS_IMAGES") == "1":
      s.screenshot(os.path.join(ROOT, "docs", "images", "report.png"), full_page=True)


def test_report_shows_consistency_tables_and_no_extra_images(tmp_path):
  w, _ = _evaluation(tmp_path)
  for m, (psnr, epe) in (("a", (50.0, 0.1)), ("b", (12.0, 0.9))):
    for s in SCENES:
      path = layout.record_path(w, m, s)
      rec = json.loads(open(path, encoding="utf-8").read())
      rec["consistency"] = {"pairs": ["-10/+20"],
                            "reprojection": {"-10/+20": {"psnr": psnr + int(s), "pixels": 9}},
                            "flow_epe": {"-10/+20": epe, "mean": epe}}
      writers.save_json(path, rec)
  table = eval_table.assemble(w, ["a", "b"], ANGLES, extractor=None)
  eval_table.write_table(w, table, extractor=None)
  text = open(os.path.join(w, "report.html"), encoding="utf-8").read()
  assert text.count('class="consistency"') == 2
  reprojection = text.split('data-measure="reprojection"')[1].split("</table>")[0]
  assert "<td>a</td><td><b>51.50</b><span class=\"n\">n=2</span></td>" in reprojection
  assert "<td>b</td><td>13.50<span class=\"n\">n=2</span></td>" in reprojection
  flow = text.split('data-measure="flow_epe"')[1].split("</table>")[0]
  assert "<td>a</td><td><b>0.100</b>" in flow and "<td>b</td><td>0.900<" in flow
  srcs = re.findall(r'<img[^>]* src="([^"]+)"', text)
  assert len(srcs) == 1 + len(SCENES) * 3 * len(ANGLES)  # the grids as before
