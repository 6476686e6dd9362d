"""Fidelity on real photographs: the completed scene at yaw vs the exact homography warp.

Usage:  python benchmarks/fidelity_bench.py [--photos astronaut,chelsea] [--max-side 0]
            [--size 1200x680] [--r0] [--set optimise.iters=5 ...] [--check]
            [--results docs/results.md]

For each scikit-image photograph (real photographs that ship with the package): the
default pipeline at the photo's own resolution (or capped to `--max-side`), 70 degree
horizontal field of view, no depth (a pure-rotation schedule places I0 on a plane, which
is exact there), OpenCV Telea inpainting. Then the final scene is rendered at yaw 0,
+-10, +-20, +-30 and compared, on the pixels I0 covers (eroded 3 px), with
`cv2.warpPerspective(I0, K R K^-1)` (bicubic; I0 itself at yaw 0). Prints one row per
photo: size, wall time, PSNR per angle.

`--check` exits 1 when a photo misses the targets (>= ROTATED_DB rotated, >= INPUT_DB at
yaw 0), naming it: `tests/fidelity_test.py` asserts them on one photograph, and CI runs
this on the other four when its time allows (.ci/run). `--results FILE` writes the table,
with the date, commit and command, between the `fidelity_bench` markers of FILE
(docs/results.md).
"""

from __future__ import annotations

import argparse
import ast
import os
import sys
import tempfile
import time

import cv2
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import results_block  # pylint: disable=wrong-import-position

from configs import default  # pylint: disable=wrong-import-position
from fd_jax import allocator  # pylint: disable=wrong-import-position
from fd_jax.splatting import native  # pylint: disable=wrong-import-position
from fd_jax.completion import (  # pylint: disable=wrong-import-position
    pipeline, reproject, schedule, stages)
from fd_jax.data import inputs  # pylint: disable=wrong-import-position
from fd_jax.completion.renderer import Renderer  # pylint: disable=wrong-import-position
from fd_jax.data import writers  # pylint: disable=wrong-import-position
from fd_jax.splatting import camera as camera_lib  # pylint: disable=wrong-import-position

PHOTOS = ("astronaut", "coffee", "chelsea", "rocket", "motorcycle")
ANGLES = (-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0)
ROTATED_DB, INPUT_DB = 33.0, 38.0  # the targets (issue #13): rotated views, yaw 0
BEGIN, END = "<!-- fidelity_bench:begin -->", "<!-- fidelity_bench:end -->"


def photo(name: str) -> np.ndarray:
  from skimage import data  # pylint: disable=import-outside-toplevel
  image = data.stereo_motorcycle()[0] if name == "motorcycle" else getattr(data, name)()
  return np.asarray(image[..., :3], np.float32) / 255.0


def resized(image: np.ndarray, width: int, height: int) -> np.ndarray:
  """`image` centre-cropped to the aspect width:height, resized (bicubic) to that size."""
  h, w = image.shape[:2]
  if w * height > h * width:
    cw, ch = round(h * width / height), h
  else:
    cw, ch = w, round(w * height / width)
  top, left = (h - ch) // 2, (w - cw) // 2
  crop = image[top:top + ch, left:left + cw]
  return np.clip(cv2.resize(crop, (width, height), interpolation=cv2.INTER_CUBIC), 0.0, 1.0)


def fidelity(scene, view, config) -> list[float]:
  """PSNR (dB) per ANGLES of `scene` against the homography warp of I0 on what I0 saw."""
  renderer, cam, image = Renderer(config), view.camera, view.image
  out = []
  for a in ANGLES:
    dst = camera_lib.rotate_yaw(cam, a)
    ref, seen = reproject.warp_rotation(image, cam, dst)
    if a == 0.0:
      ref = image
    seen = cv2.erode(seen.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    err = np.mean((renderer(scene, dst).rgb[seen] - ref[seen]) ** 2)
    out.append(float(-10.0 * np.log10(err)))
  return out


def misses(psnrs, name) -> list[str]:
  """The angles of `psnrs` (one per ANGLES) below their target, as readable lines."""
  out = []
  for angle, p in zip(ANGLES, psnrs):
    need = INPUT_DB if angle == 0 else ROTATED_DB
    if not p >= need:
      out.append(f"{name} at yaw {angle:+.0f}: {p:.2f} dB < {need} dB")
  return out


def apply_sets(config, items) -> None:
  """`--set KEY=VALUE ...` config overrides: each value a Python literal, else a string."""
  for item in items:
    key, value = item.split("=", 1)
    try:
      value = ast.literal_eval(value)
    except (ValueError, SyntaxError):
      pass  # a plain string
    config.update_from_flattened_dict({key: value})


def write_results(path: str, lines: list[str]) -> None:
  results_block.write(path, BEGIN, END, lines, program="fidelity_bench.py")


def main():
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--photos", default=",".join(PHOTOS))
  parser.add_argument("--max-side", type=int, default=0,
                      help="input.max_side: cap the longer side (0: none)")
  parser.add_argument("--size", default="", metavar="WxH",
                      help="centre-crop each photo to this aspect and resize it (bicubic) to "
                           "this size first, e.g. 1200x680 for a timing at Replica's size")
  parser.add_argument("--r0", action="store_true",
                      help="score the input-only scene R0 (no loop, no optimisation)")
  parser.add_argument("--turntable", action="store_true",
                      help="write the turntable video too (the default config's outputs)")
  parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                      help="config overrides, e.g. optimise.iters=5")
  parser.add_argument("--check", action="store_true",
                      help=f"exit 1 when a photo is below {ROTATED_DB} dB rotated or "
                           f"{INPUT_DB} dB at yaw 0")
  parser.add_argument("--results", default="", metavar="FILE",
                      help="write the table into FILE's fidelity_bench block "
                           "(docs/results.md)")
  args = parser.parse_args()
  if args.results and not os.path.isfile(args.results):
    parser.error(f"--results {args.results}: no such file")
  allocator.reuse_freed_memory()  # as every fd_jax program does (fd_jax/allocator.py)
  print(f"# rasterizer: {native.summary()}", flush=True)
  names = [p.strip() for p in args.photos.split(",") if p.strip()]
  unknown = sorted(set(names) - set(PHOTOS))
  if unknown:
    parser.error(f"unknown photos {unknown}; choose from {', '.join(PHOTOS)}")
  table = ["| photo | size | time s | " + " | ".join(f"{a:+.0f}" for a in ANGLES) + " |",
           "| --- | --- | ---: | " + " | ".join("---:" for _ in ANGLES) + " |"]
  print("\n".join(table))
  failed = []
  with tempfile.TemporaryDirectory() as tmp:
    for name in names:
      image = photo(name)
      if args.size:
        image = resized(image, *(int(v) for v in args.size.lower().split("x")))
      path = os.path.join(tmp, f"{name}.png")
      writers.save_png(path, image)
      c = default.get_config()  # width = height = 0: the photo's own size
      c.input.image, c.input.hfov_deg = path, 70.0
      c.input.max_side = args.max_side
      c.output.turntable = args.turntable
      apply_sets(c, args.set)
      t = time.perf_counter()
      if args.r0:
        poses = schedule.evaluation_poses(schedule.poses_from_config(c.schedule))
        view = inputs.load_input(c.input, poses)
        scene, _ = stages.initial_scene(c, view, stages.make_predictor(c))
      else:
        done = pipeline.complete(c, os.path.join(tmp, f"run_{name}"))
        scene, view = done.scene, done.view
      seconds = time.perf_counter() - t
      row = fidelity(scene, view, c)
      h, w = view.image.shape[:2]
      table.append(f"| {name} | {w}x{h} | {seconds:.0f} | " + " | ".join(f"{p:.2f}" for p in row)
                   + " |")
      print(table[-1], flush=True)
      failed += misses(row, name)
      if not args.r0:
        print("  stages (s): " + ", ".join(f"{k} {v:.1f}"
                                         for k, v in done.metrics["timing_s"].items()),
              file=sys.stderr, flush=True)
  if args.results:
    write_results(args.results, table)
  if args.check and failed:
    print("fidelity below target: " + "; ".join(failed), file=sys.stderr)
    raise SystemExit(1)


if __name__ == "__main__":
  main()
