"""Native kernels by thread count: peak RSS and forward+backward time, fresh processes.

Usage:  python benchmarks/threads_bench.py [--threads 2,8,16] [--rounds 3] [--repeats 3]
            [--scene rgbd_680x1200] [--tile-size 8] [--source OLD.cc] [--out results.json]

Each (round, thread count, kernel source) runs in a fresh process with
FD_JAX_NATIVE_THREADS set, so its peak RSS (`ru_maxrss`: the scene, compilation and the
jitted forward + backward of `rasterize_bench.py`'s loss) is its own. Rounds alternate
the sources and thread counts (A/B on a shared machine); each process reports the median
of `--repeats` calls after one warm-up, and the summary is the median over rounds.
`--source OLD.cc` adds the native kernels built from another source file (e.g.
`git show <commit>:fd_jax/splatting/native_kernels.cc > /tmp/old.cc`) as a second
build (the kernel cache is keyed by source, so both coexist).

`--backward-ab` (with `--source`) instead times the compositing backward kernel alone in
one process, the current and the other build's handler called in turn on the same
operands, for each thread count (alternating calls cancel much of a shared machine's
noise): `--repeats` pairs, medians. Its peak RSS is not per build.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time



def _scene(scene: str, tile_size: int):
  """(arrays, width, height, planned capacity) of rasterize_bench's scene `scene`."""
  import jax.numpy as jnp  # pylint: disable=import-outside-toplevel

  import rasterize_bench  # pylint: disable=import-outside-toplevel
  from fd_jax.splatting import rasterizer as rast  # pylint: disable=import-outside-toplevel
  n, width, height = rasterize_bench.SCENES[scene]
  args = (rasterize_bench.rgbd_scene(width, height) if n is None
          else rasterize_bench.random_scene(n, width, height))
  means, quats, scales, opacities, sh, viewmat, K = (jnp.asarray(a) for a in args)
  cap = rast.plan_capacity(means, quats, scales, opacities, viewmat, K, width=width,
                           height=height, tile_size=tile_size, margin=1.1)
  return (means, quats, scales, opacities, sh, viewmat, K), width, height, cap

def child(scene: str, tile_size: int, repeats: int, source: str) -> dict:
  """One measurement in this process (run by the parent with FD_JAX_NATIVE_THREADS set)."""
  import jax  # pylint: disable=import-outside-toplevel
  import jax.numpy as jnp  # pylint: disable=import-outside-toplevel
  import pathlib  # pylint: disable=import-outside-toplevel

  from fd_jax import allocator  # pylint: disable=import-outside-toplevel
  from fd_jax.splatting import native  # pylint: disable=import-outside-toplevel
  from fd_jax.splatting import rasterizer as rast  # pylint: disable=import-outside-toplevel

  allocator.reuse_freed_memory()  # as every fd_jax program does
  if source:
    native.SOURCE = pathlib.Path(source)
  assert native.backend() == "native", "the native kernels do not build here"
  (means, quats, scales, opacities, sh, viewmat, K), width, height, cap = _scene(scene,
                                                                              tile_size)
  kw = dict(width=width, height=height, sh_degree=3, tile_size=tile_size,
            tile_capacity=cap.tile_capacity, max_intersections=cap.max_intersections)

  def loss(params):
    out = rast.rasterize(*params, viewmat, K, **kw)
    return jnp.sum(out.rgb) + jnp.sum(out.alpha) + 0.1 * jnp.sum(out.depth)

  params = (means, quats, scales, opacities, sh)
  grad = jax.jit(jax.grad(loss))
  jax.block_until_ready(grad(params))
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(grad(params))
    times.append((time.perf_counter() - t0) * 1e3)
  return dict(threads=native._threads(), gaussians=int(means.shape[0]),  # pylint: disable=protected-access
              fwd_bwd_ms=round(statistics.median(times), 1),
              peak_rss_mb=round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0))


def _cpu_s() -> float:
  usage = resource.getrusage(resource.RUSAGE_SELF)
  return usage.ru_utime + usage.ru_stime


def backward_ab(scene: str, tile_size: int, repeats: int, source: str, threads: list[int]):
  """Median ms of the compositing backward, current vs `source`, calls alternating."""
  import ctypes  # pylint: disable=import-outside-toplevel
  import pathlib  # pylint: disable=import-outside-toplevel

  import jax  # pylint: disable=import-outside-toplevel
  import jax.numpy as jnp  # pylint: disable=import-outside-toplevel
  import numpy as np  # pylint: disable=import-outside-toplevel

  from fd_jax import allocator  # pylint: disable=import-outside-toplevel
  from fd_jax.splatting import binning, compositing  # pylint: disable=import-outside-toplevel
  from fd_jax.splatting import native, projection  # pylint: disable=import-outside-toplevel
  from fd_jax.splatting import rasterizer as rast  # pylint: disable=import-outside-toplevel
  from fd_jax.splatting import sh as sh_lib  # pylint: disable=import-outside-toplevel
  # pylint: disable=protected-access
  allocator.reuse_freed_memory()
  assert native.backend() == "native", "the native kernels do not build here"
  current = native.SOURCE
  native.SOURCE = pathlib.Path(source)
  try:
    other = ctypes.cdll.LoadLibrary(str(native.build()))
  finally:
    native.SOURCE = current
  targets = {"current": "fd_jax_FdCompositeBackwardF32", "other": "fd_jax_ab_FdCompositeBackwardF32"}
  jax.ffi.register_ffi_target(targets["other"], jax.ffi.pycapsule(other.FdCompositeBackwardF32),
                              platform="cpu")
  (means, quats, scales, opacities, sh, viewmat, K), width, height, cap = _scene(scene,
                                                                              tile_size)
  proj = rast.project(means, quats, scales, opacities, viewmat, K, width=width, height=height)
  ntx, nty = binning.tile_grid(width, height, tile_size)
  gauss_idx, loads, *_ = jax.jit(lambda p: binning.bin_gaussians(
      p, width, height, tile_size, cap.max_intersections,
      binning.round_up(cap.tile_capacity, compositing.UNROLL)))(proj)
  table = projection.attribute_table(proj, opacities, sh_lib.sh_to_color(3, sh, means))
  pix = compositing.pixel_grid(ntx, nty, tile_size, jnp.float32)
  outputs = native.forward(table, gauss_idx, pix, loads)
  operands = (table, gauss_idx, pix, loads, *outputs, *(jnp.ones_like(o) for o in outputs))
  shape = jax.ShapeDtypeStruct(table.shape, table.dtype)
  rows = []
  for t in threads:
    calls = {k: jax.jit(lambda *a, target=v: jax.ffi.ffi_call(target, shape)(
        *a, num_threads=np.int64(t))) for k, v in targets.items()}
    for fn in calls.values():
      jax.block_until_ready(fn(*operands))
    times = {k: [] for k in calls}
    cpu = {k: [] for k in calls}  # CPU seconds of the process (all threads) per call
    for _ in range(repeats):
      for k, fn in calls.items():
        c0, t0 = _cpu_s(), time.perf_counter()
        jax.block_until_ready(fn(*operands))
        times[k].append((time.perf_counter() - t0) * 1e3)
        cpu[k].append((_cpu_s() - c0) * 1e3)
    row = dict(threads=t, **{f"{k}_bwd_ms": round(statistics.median(v), 1)
                             for k, v in times.items()},
               **{f"{k}_bwd_cpu_ms": round(statistics.median(v), 1) for k, v in cpu.items()},
               load_average=round(os.getloadavg()[0], 2))
    rows.append(row)
    print(json.dumps(row), flush=True)
  return rows


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--threads", default="2,8,16")
  parser.add_argument("--rounds", type=int, default=3)
  parser.add_argument("--repeats", type=int, default=3)
  parser.add_argument("--scene", default="rgbd_680x1200")
  parser.add_argument("--tile-size", type=int, default=8)
  parser.add_argument("--source", default="", help="a second kernel source to compare with")
  parser.add_argument("--out", default="", help="also write the rows and summary as JSON")
  parser.add_argument("--backward-ab", action="store_true",
                      help="time the backward kernel alone, current vs --source, in one process")
  parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
  args = parser.parse_args()
  if args.backward_ab:
    if not args.source:
      sys.exit("--backward-ab needs --source OTHER.cc")
    rows = backward_ab(args.scene, args.tile_size, args.repeats, args.source,
                       [int(t) for t in args.threads.split(",")])
    if args.out:
      with open(args.out, "w", encoding="utf-8") as f:
        json.dump(dict(scene=args.scene, tile_size=args.tile_size, rows=rows), f, indent=1)
    return
  if args.child:
    print(json.dumps(child(args.scene, args.tile_size, args.repeats, args.source)))
    return
  sources = [("current", "")] + ([("other", args.source)] if args.source else [])
  rows = []
  for r in range(args.rounds):
    for threads in args.threads.split(","):
      # Alternate which source goes first from round to round.
      for label, source in (sources if r % 2 == 0 else sources[::-1]):
        cmd = [sys.executable, os.path.abspath(__file__), "--child", "--scene", args.scene,
               "--tile-size", str(args.tile_size), "--repeats", str(args.repeats),
               "--source", source]
        env = dict(os.environ, FD_JAX_NATIVE_THREADS=threads)
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
          sys.exit(f"threads_bench child failed ({label}, {threads} threads):\n{proc.stderr}")
        row = dict(json.loads(proc.stdout.strip().splitlines()[-1]), round=r, source=label,
                   load_average=round(os.getloadavg()[0], 2))
        rows.append(row)
        print(json.dumps(row), flush=True)
  summary = []
  for label, _ in sources:
    for threads in args.threads.split(","):
      mine = [r for r in rows if r["source"] == label and r["threads"] == int(threads)]
      summary.append(dict(source=label, threads=int(threads),
                          fwd_bwd_ms=statistics.median(r["fwd_bwd_ms"] for r in mine),
                          peak_rss_mb=statistics.median(r["peak_rss_mb"] for r in mine),
                          runs=len(mine)))
      print("# " + "  ".join(f"{k}={v}" for k, v in summary[-1].items()), flush=True)
  if args.out:
    with open(args.out, "w", encoding="utf-8") as f:
      json.dump(dict(scene=args.scene, tile_size=args.tile_size, repeats=args.repeats,
                     rows=rows, summary=summary), f, indent=1)


if __name__ == "__main__":
  main()
