"""Assembling the table from per-scene records and features; markdown and plot."""

import json
import os

import numpy as np
import pytest
from PIL import Image

from fd_jax.data import writers
from fd_jax.errors import UserError
from fd_jax.evaluation import distribution_metrics as dm
from fd_jax.evaluation import runner as evaluation
from fd_jax.evaluation import table as eval_table

ANGLES = [-10.0, 20.0]


def _write(workdir, method, scene, psnr, clip=None, hole=True, feats=None):
  rec = {"angles": {evaluation.angle_key(a): {
      "psnr": psnr + i, "ssim": 0.5 + 0.1 * i, "psnr_hole": (psnr - 5 + i) if hole else None,
      "hole_fraction": 0.2 if hole else 0.0, "clip": clip} for i, a in enumerate(ANGLES)}}
  writers.save_json(evaluation.record_path(workdir, method, scene), rec)
  if feats is not None:
    writers.save_npz(evaluation.feature_path(workdir, "inception_fid", method, scene),
                    features=feats, angles=np.asarray(ANGLES))


def _fixture(tmp_path, with_features=True):
  w = str(tmp_path)
  rng = np.random.default_rng(0)
  feats = {}
  for s in ("1", "2", "3"):
    for m in ("_gt", "a", "b"):
      feats[m, s] = rng.normal(size=(len(ANGLES), 8)) + (0 if m == "_gt" else 1 if m == "a" else 3)
      if with_features and m == "_gt":
        writers.save_npz(evaluation.feature_path(w, "inception_fid", "_gt", s),
                        features=feats[m, s], angles=np.asarray(ANGLES))
  for s, base in (("1", 20.0), ("2", 22.0), ("3", 24.0)):
    _write(w, "a", s, base, clip=0.25, hole=s != "3",
           feats=feats["a", s] if with_features else None)
    _write(w, "b", s, base - 4, feats=feats["b", s] if with_features else None)
  return w, feats


def test_assemble_means_counts_and_distribution_metrics(tmp_path):
  w, feats = _fixture(tmp_path)
  t = eval_table.assemble(w, ["a", "b"], ANGLES)
  assert list(t) == ["a", "b"] and list(t["a"]) == ["-10", "+20"]
  a = t["a"]["+20"]
  assert a["n"] == 3
  assert a["psnr"] == pytest.approx(23.0) and a["ssim"] == pytest.approx(0.6)
  assert a["psnr_hole"] == pytest.approx(np.mean([16.0, 18.0]))  # scene 3 has no hole
  assert a["clip"] == pytest.approx(0.25) and t["b"]["+20"]["clip"] is None
  real = np.stack([feats["_gt", s][1] for s in "123"])
  fake = np.stack([feats["a", s][1] for s in "123"])
  assert a["fid"] == pytest.approx(dm.frechet_distance_features(real, fake))
  assert a["kid"] == pytest.approx(dm.kid(real, fake)[0])
  assert t["b"]["+20"]["fid"] > a["fid"]  # b's features are further from the truth


def test_assemble_without_features_gives_no_fid(tmp_path):
  w, _ = _fixture(tmp_path, with_features=False)
  t = eval_table.assemble(w, ["a", "b"], ANGLES)
  assert t["a"]["-10"]["fid"] is None and t["a"]["-10"]["kid"] is None
  t = eval_table.assemble(w, ["a"], ANGLES, extractor=None)
  assert t["a"]["-10"]["fid"] is None


def test_a_missing_shard_is_named_unless_partial(tmp_path):
  w, _ = _fixture(tmp_path)
  os.remove(evaluation.record_path(w, "b", "2"))
  with pytest.raises(UserError, match="method b has no record for scene\\(s\\) 2"):
    eval_table.assemble(w, ["a", "b"], ANGLES)
  t = eval_table.assemble(w, ["a", "b"], ANGLES, allow_partial=True)
  assert t["b"]["-10"]["n"] == 2 and t["a"]["-10"]["n"] == 3
  with pytest.raises(UserError, match="no records"):
    eval_table.assemble(w, ["zzz"], ANGLES)


def test_markdown_layout_na_and_best_values(tmp_path):
  w, _ = _fixture(tmp_path)
  t = eval_table.assemble(w, ["a", "b"], ANGLES)
  md = eval_table.to_markdown(t)
  lines = md.splitlines()
  header = next(l for l in lines if l.startswith("| method | -10° FID"))
  assert header.count("|") == 2 + 6 * len(ANGLES)  # angles as column groups of 6 metrics
  row_b = next(l for l in lines if l.startswith("| b | "))
  assert "n/a" in row_b  # no CLIP model: n/a, never a number
  assert "n = 3" in md and "biased" in md
  psnr = md[md.index("**psnr**"):]
  assert "| a | **22.00** | **23.00** |" in psnr  # best of each column in bold
  fid = md[md.index("**fid**"):]
  assert "| a | **" in fid


def test_write_table_files(tmp_path):
  w, _ = _fixture(tmp_path)
  t = eval_table.assemble(w, ["a", "b"], ANGLES)
  eval_table.write_table(w, t)
  assert json.loads((tmp_path / "table.json").read_text())["a"]["+20"]["n"] == 3
  assert (tmp_path / "table.md").read_text().startswith("Scenes per cell")
  im = Image.open(tmp_path / "plot.png")
  assert im.size[0] == 3 * 360 and im.size[1] > 2 * 250
  colours = {tuple(c) for c in np.asarray(im.convert("RGB")).reshape(-1, 3)[::7]}
  assert (0, 114, 178) in colours and (213, 94, 0) in colours  # one line per method
  assert not [p for p in os.listdir(w) if p.startswith(".tmp")]


def test_scenes_json_names_the_scenes_no_method_has_yet(tmp_path):
  w, _ = _fixture(tmp_path)
  writers.save_json(os.path.join(w, "scenes.json"), {"root": "x", "scenes": ["1", "2", "3", "4"]})
  with pytest.raises(UserError, match="method a has no record for scene\\(s\\) 4"):
    eval_table.assemble(w, ["a", "b"], ANGLES)
  assert eval_table.assemble(w, ["a", "b"], ANGLES, allow_partial=True)["a"]["-10"]["n"] == 3


def test_fid_and_kid_need_two_scenes(tmp_path):
  w = str(tmp_path)
  rng = np.random.default_rng(1)
  for m in ("_gt", "a"):
    feats = rng.normal(size=(len(ANGLES), 8))
    if m == "_gt":
      writers.save_npz(evaluation.feature_path(w, "inception_fid", "_gt", "1"), features=feats,
                      angles=np.asarray(ANGLES))
    else:
      _write(w, "a", "1", 20.0, feats=feats)
  cell = eval_table.assemble(w, ["a"], ANGLES)["a"]["+20"]
  assert cell["n"] == 1 and cell["psnr"] == pytest.approx(21.0)
  assert cell["fid"] is None and cell["kid"] is None  # one scene: no distribution


def test_rows_carry_the_records_labels(tmp_path):
  """A method whose records have a label (r0_only: which predictor made R0) is named by
  it beside the method in the markdown, the plot's legend and the report; records
  without one (older runs) keep the bare name."""
  w = str(tmp_path)
  for s, base in (("1", 20.0), ("2", 22.0)):
    _write(w, "r0_only", s, base)
    path = evaluation.record_path(w, "r0_only", s)
    rec = json.loads(open(path, encoding="utf-8").read())
    writers.save_json(path, {**rec, "kind": "r0_only", "label": "R0 only (geometric)"})
    _write(w, "b", s, base + 1)
  t = eval_table.assemble(w, ["r0_only", "b"], ANGLES, extractor=None)
  eval_table.write_table(w, t, extractor=None)
  md = (tmp_path / "table.md").read_text()
  assert "| r0_only: R0 only (geometric) | " in md and "| b | " in md
  assert md.count("R0 only (geometric)") == 1 + 6  # the Table 1 row and one per metric
  html = (tmp_path / "report.html").read_text()
  assert "r0_only: R0 only (geometric)" in html
  assert json.loads((tmp_path / "table.json").read_text()).keys() == {"r0_only", "b"}


def _with_consistency(workdir, method, scene, psnrs, epes, pixels=(400, 0)):
  """Adds a hand-written `consistency` (two pairs) to a record `_write` made."""
  path = evaluation.record_path(workdir, method, scene)
  rec = json.loads(open(path, encoding="utf-8").read())
  pairs = ["-10/+20", "+20/+30"]
  rec["consistency"] = {
      "pairs": pairs,
      "reprojection": {p: {"psnr": v, "pixels": n} for p, v, n in zip(pairs, psnrs, pixels)},
      "flow_epe": {**dict(zip(pairs, epes)), "mean": float(np.mean(epes))}}
  writers.save_json(path, rec)


def test_consistency_is_assembled_per_method_and_pair(tmp_path):
  """Means over the scenes; a pair without pixels (psnr None) does not count in its
  mean and n; a method whose records have none (an older run) is left out."""
  w, _ = _fixture(tmp_path, with_features=False)
  _with_consistency(w, "a", "1", [40.0, None], [0.2, 0.4])
  _with_consistency(w, "a", "2", [44.0, 30.0], [0.4, 0.6], pixels=(200, 50))
  # scene 3 of a has no consistency (a record written before it existed)
  t = eval_table.assemble(w, ["a", "b"], ANGLES, extractor=None)
  assert list(t) == ["a", "b", "consistency"]
  c = t["consistency"]
  assert list(c) == ["a"]  # b's records have none
  a = c["a"]
  assert a["n"] == 2 and a["pairs"] == ["-10/+20", "+20/+30"]
  assert a["reprojection"]["-10/+20"] == {"psnr": pytest.approx(42.0), "n": 2,
                                          "pixels": pytest.approx(300.0)}
  assert a["reprojection"]["+20/+30"] == {"psnr": pytest.approx(30.0), "n": 1,
                                          "pixels": pytest.approx(25.0)}
  assert a["flow_epe"] == {"-10/+20": pytest.approx(0.3), "+20/+30": pytest.approx(0.5),
                           "mean": pytest.approx(0.4)}
  # The per-angle cells are as without consistency.
  assert t["a"]["+20"]["psnr"] == pytest.approx(23.0)


def test_records_without_consistency_assemble_as_before(tmp_path):
  w, _ = _fixture(tmp_path, with_features=False)
  t = eval_table.assemble(w, ["a", "b"], ANGLES, extractor=None)
  assert "consistency" not in t
  eval_table.write_table(w, t, extractor=None)
  assert "consistency" not in (tmp_path / "table.md").read_text()
  assert "consistency" not in json.loads((tmp_path / "table.json").read_text())
  # A pair no scene has pixels for is None in the table, never NaN (strict JSON).
  _with_consistency(w, "a", "1", [None, None], [0.2, 0.4], pixels=(0, 0))
  t = eval_table.assemble(w, ["a", "b"], ANGLES, extractor=None)
  assert t["consistency"]["a"]["reprojection"]["-10/+20"] == {"psnr": None, "n": 0,
                                                              "pixels": 0.0}
  eval_table.write_table(w, t, extractor=None)
  text = (tmp_path / "table.json").read_text()
  assert "NaN" not in text and json.loads(text)["consistency"]["a"]["n"] == 1


def test_markdown_and_report_show_consistency_best_in_bold(tmp_path):
  w, _ = _fixture(tmp_path, with_features=False)
  for s in ("1", "2", "3"):
    _with_consistency(w, "a", s, [40.0, 30.0], [0.2, 0.4])
    _with_consistency(w, "b", s, [20.0, 35.0], [0.6, 0.1])
  t = eval_table.assemble(w, ["a", "b"], ANGLES, extractor=None)
  eval_table.write_table(w, t, extractor=None)
  md = (tmp_path / "table.md").read_text()
  rep = md[md.index("**consistency: reprojection PSNR** (dB, higher is better)"):]
  assert "| method | -10/+20 | +20/+30 |" in rep
  assert "| a | **40.00** | 30.00 |" in rep and "| b | 20.00 | **35.00** |" in rep
  flow = md[md.index("**consistency: flow EPE** (px, lower is better)"):]
  assert "| method | -10/+20 | +20/+30 | mean |" in flow
  assert "| a | **0.200** | 0.400 | **0.300** |" in flow
  assert "| b | 0.600 | **0.100** | 0.350 |" in flow
  # The per-angle tables still list only the methods.
  assert "| consistency |" not in md
  html = (tmp_path / "report.html").read_text()
  section = html[html.index("<h2>Multi-view consistency</h2>"):html.index("<h2>Images</h2>")]
  reprojection = section.split('data-measure="reprojection"')[1].split("</table>")[0]
  assert "<b>40.00</b><span class=\"n\">n=3</span>" in reprojection
  flow = section.split('data-measure="flow_epe"')[1].split("</table>")[0]
  assert "<th>mean</th>" in flow and "<b>0.300</b>" in flow
  assert "scene consistency" not in html  # no image grid for the consistency key
