"""Flash3D predictor benchmark: one jitted forward (image + depth -> Gaussians) on the CPU.

Usage:  python benchmarks/flash3d_bench.py [--width 576 --height 320 --pad 32]
            [--repeats 5] [--params FILE.npz] [--markdown]

The paper's working size 576x320 with Flash3D's 32 px border is a 640x384 network input
(already a multiple of 32, so no extra padding). Random weights (`init_params`) unless
--params is given: the cost does not depend on the values. Input: the embedded synthetic
room's RGB-D view at that size. Reports the median of `repeats` timed calls after one
compiling call, the compile time (first call minus the median) and the process's peak RSS.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import time

from fd_jax import allocator, cli
from fd_jax.splatting import native
from fd_jax.data import inputs
from fd_jax.data import writers
from fd_jax.errors import UserError


class _Parser(argparse.ArgumentParser):
  """argparse with the project's one-line errors (exit 2)."""

  def error(self, message):
    cli.fail(message)


def _parse_args(argv=None):
  parser = _Parser(description=__doc__.splitlines()[0])
  parser.add_argument("--width", type=int, default=576)
  parser.add_argument("--height", type=int, default=320)
  parser.add_argument("--pad", type=int, default=32)
  parser.add_argument("--repeats", type=int, default=5)
  parser.add_argument("--params", default="")
  parser.add_argument("--markdown", action="store_true")
  args = parser.parse_args(argv)
  for name in ("width", "height"):
    if getattr(args, name) < inputs.MIN_SIDE_PX:
      raise UserError(f"--{name}={getattr(args, name)} must be at least {inputs.MIN_SIDE_PX}")
  if args.pad < 0:
    raise UserError(f"--pad={args.pad} must be 0 or more")
  if args.repeats < 1:
    raise UserError(f"--repeats={args.repeats} must be 1 or more")
  if args.params and not os.path.isfile(args.params):
    raise UserError(f"--params {args.params} not found (write it with "
                    "experiments/convert_flash3d.py)")
  return args


def main():
  try:
    args = _parse_args()
    allocator.reuse_freed_memory()  # as every fd_jax program does (fd_jax/allocator.py)
    print(f"# rasterizer: {native.summary()}", flush=True)
    _bench(args)
  except UserError as e:
    cli.fail(str(e))


def _bench(args):
  import jax  # pylint: disable=import-outside-toplevel
  from fd_jax.completion import flash3d, flash3d_checkpoint  # pylint: disable=import-outside-toplevel
  from fd_jax.data import synthetic  # pylint: disable=import-outside-toplevel

  if args.params:
    params, _ = flash3d_checkpoint.load_params(args.params)
  else:
    params = flash3d.init_params(jax.random.PRNGKey(0))
  room = synthetic.make_room(0)
  cam = synthetic.default_camera(width=args.width, height=args.height)
  image, depth = synthetic.render_view(room, cam, supersample=1)
  predictor = flash3d.Flash3DPredictor(params, pad=args.pad)

  t = time.perf_counter()
  jax.block_until_ready(predictor(image, depth, cam))
  first = time.perf_counter() - t
  times = []
  for _ in range(args.repeats):
    t = time.perf_counter()
    scene = jax.block_until_ready(predictor(image, depth, cam))
    times.append(time.perf_counter() - t)
  median = statistics.median(times)
  left, top, right, bottom = flash3d.network_padding(args.width, args.height, args.pad)
  result = {
      "image": f"{args.width}x{args.height}",
      "network_input": f"{args.width + left + right}x{args.height + top + bottom}",
      "gaussians": int(scene.capacity),
      "forward_ms": round(1e3 * median, 1),
      "min_ms": round(1e3 * min(times), 1),
      "compile_s": round(first - median, 1),
      "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
      "repeats": args.repeats,
      "params": flash3d.num_params(params),
      "jax": jax.__version__,
      "device": jax.devices()[0].device_kind,
      "machine": platform.machine(),
  }
  if args.markdown:
    print("| image | network input | Gaussians | forward ms (median) | min ms | compile s | "
          "peak RSS MB |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
    print(f"| {result['image']} | {result['network_input']} | {result['gaussians']:,} | "
          f"{result['forward_ms']} | {result['min_ms']} | {result['compile_s']} | "
          f"{result['peak_rss_mb']:,} |")
  else:
    print(writers.dumps_json(result))


if __name__ == "__main__":
  main()
