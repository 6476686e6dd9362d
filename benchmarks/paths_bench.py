"""Issue #25's targets along camera paths that move: the pipeline against warp_depth_2d.

Usage:  python benchmarks/paths_bench.py [--workdir runs/paths_bench] [--rooms 20]
            [--size 600x340] [--supersample 3] [--motorcycle-scale 0.5]
            [--results docs/results.md]

1. The path protocol (configs/eval_paths.py: forward:0.5, backward:0.5, left:0.3,
   right:0.3 and turn_right:20 then forward:0.4, two steps each) on `--rooms` rooms of
   the synthetic suite at `--size`, the pipeline at the views' own size, methods
   flashdreamer, warp_depth_2d, warp_homography, r0_only (WORKDIR/paths).
2. The yaw protocol (configs/eval_synthetic.py, the same rooms) for flashdreamer and
   warp_depth_2d: the consistency target holds at every pair of every protocol
   (WORKDIR/yaw).
3. The Middlebury motorcycle pair (experiments/motorcycle_stereo.py --complete).
Prints the tables and the targets (met or not, with the figures): the pipeline beats
warp_depth_2d on PSNR and FID at every view of every path, PSNR-hole at least level;
the pipeline's reprojection consistency >= 30 dB at every pair (with pixels) of both
protocols; on the motorcycle pair the completed scene >= 25.3 dB on the pixels that
figure was measured on (motorcycle_stereo.reference_mask; R0's larger mask is reported).
Both evaluations are resumable (a re-run with the same WORKDIR only assembles).
`--results FILE` writes the tables, with date, commit and command, between the
`paths_bench` markers of FILE. The full size (20 rooms at 600x340, supersample 3) is the
default: on the 2-core machine the path protocol took 17.4 min and the yaw protocol 7.1 min
in two `experiments/evaluate.py` shards (docs/results.md), after ~30 min writing the suite;
`--rooms 3 --size 300x170 --supersample 2` is the quick check (the path protocol ~2 min).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import results_block  # pylint: disable=wrong-import-position

# pylint: disable=wrong-import-position
from configs import default, eval_paths, eval_synthetic
from fd_jax import allocator
from fd_jax.evaluation import runner
from fd_jax.splatting import native
# pylint: enable=wrong-import-position

BEGIN, END = "<!-- paths_bench:begin -->", "<!-- paths_bench:end -->"
PIPELINE, BASELINE = "flashdreamer", "warp_depth_2d"
CONSISTENCY_DB, MOTORCYCLE_DB = 30.0, 25.3  # the targets (issue #25 item 5)


def _config(c, args):
  w, h = (int(v) for v in args.size.lower().split("x"))
  with c.unlocked():
    c.data.synthetic_count = args.rooms
    c.data.synthetic_width, c.data.synthetic_height = w, h
    c.data.synthetic_supersample = args.supersample
    c.metrics.fid_extractor = "auto"
  return c


def _f(v, fmt="{:.2f}"):
  return "n/a" if v is None else fmt.format(v)


def path_rows(table):
  """(rows of the per-view table, misses of the PSNR / FID / PSNR-hole targets)."""
  rows = ["| path | step | pose | PSNR fd / 2D | ΔPSNR | PSNR-hole fd / 2D | ΔPSNR-hole | "
          "FID fd / 2D | KID fd / 2D | PSNR homography / R0 |",
          "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
  misses = {"psnr": [], "fid": [], "psnr_hole": []}
  for name, entry in table["paths"].items():
    cells = entry["methods"]
    for i, key in enumerate(entry["views"], start=1):
      a, b = cells[PIPELINE][key], cells[BASELINE][key]
      d = lambda m: None if a[m] is None or b[m] is None else a[m] - b[m]
      if d("psnr") is None or d("psnr") <= 0:
        misses["psnr"].append(f"{name} step {i} ({_f(d('psnr'), '{:+.2f}')} dB)")
      if a["fid"] is not None and b["fid"] is not None and a["fid"] >= b["fid"]:
        misses["fid"].append(f"{name} step {i} ({a['fid']:.1f} vs {b['fid']:.1f})")
      if d("psnr_hole") is not None and d("psnr_hole") < 0:
        misses["psnr_hole"].append(f"{name} step {i} ({d('psnr_hole'):+.2f} dB)")
      rows.append(
          f"| {name} | {i} | `{key}` | {_f(a['psnr'])} / {_f(b['psnr'])} | "
          f"{_f(d('psnr'), '{:+.2f}')} | {_f(a['psnr_hole'])} / {_f(b['psnr_hole'])} | "
          f"{_f(d('psnr_hole'), '{:+.2f}')} | {_f(a['fid'], '{:.1f}')} / "
          f"{_f(b['fid'], '{:.1f}')} | {_f(a['kid'], '{:.4f}')} / {_f(b['kid'], '{:.4f}')} | "
          f"{_f(cells['warp_homography'][key]['psnr'])} / {_f(cells['r0_only'][key]['psnr'])} |")
  return rows, misses


def consistency_rows(blocks):
  """blocks: [(protocol, table["consistency"]-like {method: entry})]."""
  rows = ["| protocol | pair | fd reprojection dB (pixels) | 2D reprojection dB | "
          "fd flow EPE px | 2D flow EPE px |", "| --- | --- | ---: | ---: | ---: | ---: |"]
  misses = []
  for protocol, cons in blocks:
    fd, base = cons.get(PIPELINE), cons.get(BASELINE)
    if fd is None:
      continue
    for pair in fd["pairs"]:
      r = fd["reprojection"][pair]
      rb = base["reprojection"].get(pair, {}) if base else {}
      if r["psnr"] is not None and r["psnr"] < CONSISTENCY_DB:
        misses.append(f"{protocol} {pair} ({r['psnr']:.2f} dB)")
      rows.append(f"| {protocol} | `{pair}` | {_f(r['psnr'])} ({_f(r['pixels'], '{:.0f}')}) | "
                  f"{_f(rb.get('psnr'))} | {_f(fd['flow_epe'].get(pair), '{:.3f}')} | "
                  f"{_f(base['flow_epe'].get(pair) if base else None, '{:.3f}')} |")
  return rows, misses


def motorcycle(scale: float) -> dict:
  spec = importlib.util.spec_from_file_location(
      "motorcycle_stereo", os.path.join(ROOT, "experiments", "motorcycle_stereo.py"))
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  config = default.get_config()
  splat, _ = module.evaluate(config, scale)
  completed, _ = module.evaluate_completed(config, scale)
  return {"splat": splat, **completed}


def write_results(path: str, lines: list[str]) -> None:
  results_block.write(path, BEGIN, END, lines, program="paths_bench.py")


def main():
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--workdir", default="runs/paths_bench")
  parser.add_argument("--rooms", type=int, default=20)
  parser.add_argument("--size", default="600x340", metavar="WxH")
  parser.add_argument("--supersample", type=int, default=3)
  parser.add_argument("--motorcycle-scale", type=float, default=0.5)
  parser.add_argument("--skip-yaw", action="store_true", help="no yaw-protocol run")
  parser.add_argument("--results", default="", metavar="FILE")
  args = parser.parse_args()
  if args.results and not os.path.isfile(args.results):
    parser.error(f"--results {args.results}: no such file")
  allocator.reuse_freed_memory()
  print(f"# rasterizer: {native.summary()}", flush=True)
  paths_dir = os.path.join(args.workdir, "paths")
  table = runner.run(_config(eval_paths.get_config(), args), paths_dir)
  blocks = [(f"path {name}", cons) for name, cons in table.get("consistency", {}).items()]
  if not args.skip_yaw:
    c = _config(eval_synthetic.get_config(), args)
    with c.unlocked():
      c.data.root = os.path.join(paths_dir, "suite")  # the same rooms, already written
      c.methods = f"{PIPELINE},{BASELINE}"
    yaw = runner.run(c, os.path.join(args.workdir, "yaw"))
    blocks.insert(0, ("yaw", yaw.get("consistency", {})))
  moto = motorcycle(args.motorcycle_scale)
  views, view_misses = path_rows(table)
  cons, cons_misses = consistency_rows(blocks)
  n = {c["n"] for e in table["paths"].values() for cells in e["methods"].values()
       for c in cells.values()}
  lines = [f"Synthetic suite, {args.rooms} rooms at {args.size} (supersample "
           f"{args.supersample}), n = {', '.join(map(str, sorted(n)))} per cell; fd = "
           f"{PIPELINE} (the loop along each path, at the views' size), 2D = {BASELINE}.",
           "", *views, "", "Consistency (pairs of consecutive views; reprojection over the "
           "pixels both show and I0 did not, n/a without such pixels):", "", *cons, "",
           f"Motorcycle pair at {moto['size'][0]}x{moto['size'][1]}. The splatted left view "
           f"(`motorcycle_stereo.py`, invalid disparities left out): covered "
           f"{moto['splat']['covered_fraction']:.1%}, {moto['splat']['psnr']:.2f} dB there. The "
           f"pipeline (depth filled): on R0's covered pixels ({moto['r0_covered_fraction']:.1%}) "
           f"R0 {moto['r0_psnr_covered']:.2f} dB, the completed scene "
           f"{moto['pipeline_psnr_covered']:.2f} dB, {BASELINE} "
           f"{moto['warp_depth_2d_psnr_covered']:.2f} dB; on the pixels the depth warp lands on "
           f"({moto['seen_fraction']:.1%}) R0 {moto['r0_psnr_seen']:.2f}, completed "
           f"{moto['pipeline_psnr_seen']:.2f}, {BASELINE} {moto['warp_depth_2d_psnr_seen']:.2f} dB;"
           f" on the pixels of the {MOTORCYCLE_DB} dB figure (the single-layer splat's, "
           f"{moto['reference_fraction']:.1%}) R0 {moto['r0_psnr_reference']:.2f}, completed "
           f"{moto['pipeline_psnr_reference']:.2f}, {BASELINE} "
           f"{moto['warp_depth_2d_psnr_reference']:.2f} dB; full frame: the completed scene "
           f"{moto['pipeline_psnr']:.2f} dB (SSIM "
           f"{moto['pipeline_ssim']:.3f}), {BASELINE} {moto['warp_depth_2d_psnr']:.2f} dB (SSIM "
           f"{moto['warp_depth_2d_ssim']:.3f}).", ""]
  targets = [
      ("PSNR above warp_depth_2d at every view", view_misses["psnr"]),
      ("FID below warp_depth_2d at every view", view_misses["fid"]),
      ("PSNR-hole at least level", view_misses["psnr_hole"]),
      (f"reprojection consistency >= {CONSISTENCY_DB:g} dB at every pair", cons_misses),
      (f"motorcycle >= {MOTORCYCLE_DB} dB on the figure's covered pixels",
       [] if moto["pipeline_psnr_reference"] >= MOTORCYCLE_DB else
       [f"{moto['pipeline_psnr_reference']:.2f} dB"]),
  ]
  lines += ["Targets:", ""] + [f"- {what}: {'met' if not miss else 'NOT met: ' + '; '.join(miss)}"
                               for what, miss in targets]
  print("\n".join(lines), flush=True)
  if args.results:
    write_results(args.results, lines)


if __name__ == "__main__":
  main()
