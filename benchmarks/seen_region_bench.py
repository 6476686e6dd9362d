"""Seen-region fidelity of R0 on the synthetic rooms, against 2D warps of I0.

Usage:  python benchmarks/seen_region_bench.py [--seeds 100] [--size 1200x680]
                                               [--angles -30,-10,10,30]
                                               [--moves forward:0.25,forward:0.5,left:0.3]

What limits the pipeline where I0 saw the scene (issue #13): a pure-rotation view of the
input-only scene R0 resamples I0 through its per-pixel Gaussians, the 2D baseline
`warp_homography` through bicubic interpolation. Per room (`fd_jax.data.synthetic`, the
suite's generator: Replica intrinsics scaled to the size, ground truth rendered 3x
supersampled as the suite does, kept in float, no JPEG) it prints PSNR against the
ground truth on the pixels I0 saw at each yaw (the rotation's exact visibility, eroded
3 px) of:
  warp_nearest / warp_linear / warp_cubic / warp_lanczos: `cv2.warpPerspective(I0,
      K R K^-1)` with that interpolation (warp_cubic is `warp_homography`'s seen part);
  warp_depth_2d: I0 forward-warped through its exact depth (`depth_warp.warp_depth_2d`,
      the tent splat: bilinear interpolation where the warp is locally a shift);
  r0: the default config's R0 on the exact depth (the two-layer geometric predictor,
      colours fitted between pixel centres: `r0_fit`), rendered by the default `Renderer`;
  r0_unfitted: the same R0 with `r0_fit.iters=0` (the predictor's colours);
  r0_order_free: the same pixels as one layer of faint Gaussians (opacity 0.02, std
      0.45 px, eps2d 1e-4) rendered and divided by alpha: an order-independent
      normalised Gaussian interpolation. NOT a 3DGS render (3DGS has no division by
      alpha); it measures what front-to-back compositing order costs R0 on a plane
      the rotation tilts.
`--moves` adds translated views (`forward`, `backward`, `left`, `right`, `up`, `down`:
metres in I0's camera frame), where the rotation warps do not apply ("-") and "the pixels
I0 saw" are those the exact depth warp lands on, eroded 3 px.
The last column is yaw 0 against I0 itself.
"""

from __future__ import annotations

import argparse
import os
import sys
import types

import cv2
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from configs import default  # pylint: disable=wrong-import-position
from fd_jax import allocator  # pylint: disable=wrong-import-position
from fd_jax.splatting import native  # pylint: disable=wrong-import-position
from fd_jax import cli  # pylint: disable=wrong-import-position
from fd_jax.completion import predictor as predictor_lib  # pylint: disable=wrong-import-position
from fd_jax.completion import merge, reproject, stages  # pylint: disable=wrong-import-position
from fd_jax.completion.renderer import Renderer  # pylint: disable=wrong-import-position
from fd_jax.data import replica  # pylint: disable=wrong-import-position
from fd_jax.data import synthetic  # pylint: disable=wrong-import-position
from fd_jax.evaluation import depth_warp  # pylint: disable=wrong-import-position
from fd_jax.evaluation import metrics  # pylint: disable=wrong-import-position
from fd_jax.splatting import camera as camera_lib  # pylint: disable=wrong-import-position
from fd_jax.splatting import rasterizer  # pylint: disable=wrong-import-position

WARPS = (("warp_nearest", cv2.INTER_NEAREST), ("warp_linear", cv2.INTER_LINEAR),
         ("warp_cubic", cv2.INTER_CUBIC), ("warp_lanczos", cv2.INTER_LANCZOS4))
MOVES = {"forward": (0, 0, 1), "backward": (0, 0, -1), "left": (-1, 0, 0),
         "right": (1, 0, 0), "up": (0, -1, 0), "down": (0, 1, 0)}  # OpenCV axes


class _Parser(argparse.ArgumentParser):
  """argparse with the project's one-line errors (exit 2)."""

  def error(self, message):
    cli.fail(message)


def room_rows(seed: int, width: int, height: int, angles, moves=()) -> dict:
  """{method: [PSNR per angle..., per move..., PSNR at yaw 0 against I0]} for one room;
  `moves` are (name, metres) pairs."""
  room = synthetic.make_room(seed)
  cam = replica.suite_camera(width, height)
  image, depth = synthetic.render_view(room, cam)
  image, depth = np.asarray(image, np.float32), np.asarray(depth, np.float32)
  config = default.get_config()
  renderer = Renderer(config)
  view = types.SimpleNamespace(image=image, depth=depth, camera=cam)
  r0, _ = stages.initial_scene(config, view, stages.make_predictor(config))
  config.r0_fit.iters = 0
  r0_unfitted, _ = stages.initial_scene(config, view, stages.make_predictor(config))
  faint = merge.to_world(predictor_lib.GeometricPredictor(scale_factor=0.45, opacity=0.02)(
      image, depth, cam), cam)

  def order_free(dst):
    out = rasterizer.render(faint, dst, eps2d=1e-4)
    return np.asarray(out.rgb) / np.maximum(np.asarray(out.alpha), 1e-6)[..., None]

  rows = {name: [] for name, _ in WARPS}
  rows.update(warp_depth_2d=[], r0=[], r0_unfitted=[], r0_order_free=[])
  erode = lambda m: cv2.erode(m.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
  views = [("yaw", a) for a in angles] + [("move", m) for m in moves] + [("yaw", 0.0)]
  for kind, what in views:
    if kind == "yaw":
      dst = camera_lib.rotate_yaw(cam, what)
    else:
      dst = camera_lib.translate(cam, np.float32(what[1]) * np.asarray(MOVES[what[0]],
                                                                        np.float32))
    warp = depth_warp.warp_depth_2d(image, depth, cam, dst, rel_tol=0.05)
    if kind == "yaw" and what == 0.0:
      gt, seen = image, np.ones(image.shape[:2], bool)
    else:
      gt = np.asarray(synthetic.render_view(room, dst)[0], np.float32)
      seen = (reproject.warp_rotation(image, cam, dst)[1] if kind == "yaw"
              else ~warp.hole)
      seen = erode(seen)
    hom = reproject.rotation_homography(cam, dst) if kind == "yaw" else None
    for name, interp in WARPS:  # at yaw 0 a warp is I0 itself, after a move none: no column
      rows[name].append(np.nan if hom is None or what == 0.0 else float(metrics.psnr(
          cv2.warpPerspective(image, hom, (width, height), flags=interp), gt, seen)))
    rows["warp_depth_2d"].append(float(metrics.psnr(warp.image, gt, seen)))
    rows["r0"].append(float(metrics.psnr(renderer(r0, dst).rgb, gt, seen)))
    rows["r0_unfitted"].append(float(metrics.psnr(renderer(r0_unfitted, dst).rgb, gt, seen)))
    rows["r0_order_free"].append(float(metrics.psnr(order_free(dst), gt, seen)))
  return rows


def main():
  parser = _Parser(description=__doc__.split("\n", maxsplit=1)[0])
  parser.add_argument("--seeds", default="100", help="comma-separated room seeds")
  parser.add_argument("--size", default="1200x680", metavar="WxH")
  parser.add_argument("--angles", default="-30,-10,10,30", help="yaw angles in degrees")
  parser.add_argument("--moves", default="", help="translated views, comma-separated "
                      f"MOVE:METRES with MOVE one of {', '.join(MOVES)} (default: none)")
  args = parser.parse_args()
  allocator.reuse_freed_memory()  # as every fd_jax program does (fd_jax/allocator.py)
  print(f"# rasterizer: {native.summary()}", flush=True)
  try:
    width, height = (int(v) for v in args.size.lower().split("x"))
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    angles = [float(a) for a in args.angles.split(",") if a.strip()]
    moves = [(m.split(":")[0].strip(), float(m.split(":")[1]))
             for m in args.moves.split(",") if m.strip()]
  except (ValueError, IndexError):
    parser.error(f"--size={args.size} --seeds={args.seeds} --angles={args.angles} "
                 f"--moves={args.moves}: --size is WxH, --seeds and --angles are "
                 "comma-separated numbers, --moves comma-separated MOVE:METRES")
  unknown = sorted({m for m, _ in moves} - set(MOVES))
  if unknown:
    parser.error(f"--moves: unknown move {unknown[0]!r}; use one of {', '.join(MOVES)}")
  if min(width, height) < 32 or not seeds or not angles:
    parser.error("--size needs both sides >= 32 px and --seeds, --angles at least one value")
  if 0.0 in angles:
    parser.error("yaw 0 is always the last column; leave it out of --angles")
  total = {}
  for seed in seeds:
    for name, values in room_rows(seed, width, height, angles, moves).items():
      total.setdefault(name, []).append(values)
  heads = ([f"{a:+.0f}" for a in angles] + [f"{m} {d:g} m" for m, d in moves]
           + ["0 (vs I0)"])
  print(f"PSNR (dB) on the pixels I0 saw, {width}x{height}, mean over rooms {seeds}")
  print("| method | " + " | ".join(heads) + " |")
  print("| --- | " + " | ".join("---:" for _ in heads) + " |")
  for name, values in total.items():
    mean = np.mean(np.asarray(values), axis=0)
    print(f"| {name} | " + " | ".join("-" if np.isnan(v) else f"{v:.2f}" for v in mean)
          + " |", flush=True)


if __name__ == "__main__":
  main()
