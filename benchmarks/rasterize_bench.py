"""Rasterizer benchmark: median forward and forward+backward times after compilation.

Usage:  python benchmarks/rasterize_bench.py [--repeats 7] [--scenes 2k_128,...] [--json]
                                            [--tile-size 8] [--out results.json]
        FD_JAX_KERNELS=xla (the XLA paths instead of the native CPU kernels) and
        FD_JAX_MALLOC=system (glibc's default allocator) give the baselines.

Scenes (issue #2): random Gaussians with z ~ U[2, 6], x, y ~ U[-0.6 z, 0.6 z], scales
log-uniform in [0.02, 0.15], quats ~ N(0, 1), opacity sigmoid(N(0, 1)), SH degree 3
with coefficients 0.3 N(0, 1); fx = fy = 1.2 W, cx = W / 2, cy = H / 2; viewmat the
identity rotation with translation (0.1, -0.05, 0.2). The `rgbd_320x576` scene is one
Gaussian per pixel unprojected from an RGB-D image of the embedded synthetic room,
the shape the pipeline renders at its working size; `rgbd_680x1200` is the same at
Replica's full 1200x680 (816,000 Gaussians).

Besides wall times (medians after compilation) each row has: the compositing pieces
timed on their own (`composite_fwd_ms`, `composite_bwd_ms`), ns per evaluated
(pixel, Gaussian slot) pair of each (the XLA loop runs in lock step, every pixel of every
tile for each slot up to the longest tile list; the native kernel runs each tile's own
list, pairs = pixels per tile x sum of loads; both upper bounds where pixels saturate
earlier, as in 100k_256), the implied GFLOP/s (FLOPS_PER_PAIR_*) and its
fraction of the matmul peak, XLA's memory for the jitted
forward+backward (arguments + outputs + temporaries, from `memory_analysis`) and the
process's peak RSS so far. The first line is the machine's measured float32 peak:
a 2048^3 matmul (the peak the fractions refer to) and a fused elementwise FMA chain
(what a memory-light elementwise loop reaches under XLA:CPU).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import fd_jax
from fd_jax import allocator
from fd_jax.splatting import binning
from fd_jax.splatting import compositing
from fd_jax.splatting import native
from fd_jax.splatting import projection
from fd_jax.splatting import rasterizer as rast
from fd_jax.splatting import sh as sh_lib

SCENES = {
    "2k_128": (2_000, 128, 128),
    "2k_256": (2_000, 256, 256),
    "10k_256": (10_000, 256, 256),
    "100k_256": (100_000, 256, 256),
    "rgbd_320x576": (None, 576, 320),
    "rgbd_680x1200": (None, 1200, 680),
}
# Floating-point operations per evaluated (pixel, slot) pair, counted from the loop
# bodies (exp as one): forward ~ offsets 2, quadratic form 7, exp and opacity 2,
# tests 3, blend 5, rgb+z accumulation 8; the backward replays that and adds the
# gradient terms (~20) and its share of the two contractions (~20).
FLOPS_PER_PAIR_FWD = 27
FLOPS_PER_PAIR_BWD = 67


def random_scene(n: int, width: int, height: int, seed: int = 0):
  rng = np.random.default_rng(seed)
  z = rng.uniform(2.0, 6.0, n)
  x = rng.uniform(-0.6, 0.6, n) * z
  y = rng.uniform(-0.6, 0.6, n) * z
  means = np.stack([x, y, z], -1)
  quats = rng.normal(size=(n, 4))
  scales = np.exp(rng.uniform(np.log(0.02), np.log(0.15), (n, 3)))
  opacities = 1.0 / (1.0 + np.exp(-rng.normal(size=n)))
  sh = 0.3 * rng.normal(size=(n, 16, 3))
  viewmat = np.eye(4)
  viewmat[:3, 3] = (0.1, -0.05, 0.2)
  f = 1.2 * width
  K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
  return [np.asarray(a, np.float32) for a in (means, quats, scales, opacities, sh, viewmat, K)]


def rgbd_scene(width: int, height: int):
  """One Gaussian per pixel of the synthetic room's RGB-D view (pixel-footprint scales)."""
  from fd_jax.data import synthetic  # pylint: disable=import-outside-toplevel
  room = synthetic.make_room(0)
  cam = synthetic.default_camera(width=width, height=height)
  rgb, depth = synthetic.render_view(room, cam, supersample=1)
  fx, fy, cx, cy = (float(v) for v in (cam.fx, cam.fy, cam.cx, cam.cy))
  v, u = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
  rays = np.stack([(u + 0.5 - cx) / fx, (v + 0.5 - cy) / fy, np.ones_like(u, float)], -1)
  cam_pts = (rays * depth[..., None]).reshape(-1, 3)
  vm = np.asarray(cam.viewmat, np.float64)
  means = (cam_pts - vm[:3, 3]) @ vm[:3, :3]  # camera -> world
  n = means.shape[0]
  footprint = (depth.reshape(-1) / fx)[:, None]
  scales = np.concatenate([footprint, footprint, 0.1 * footprint], -1) * 0.7
  rot_c2w = vm[:3, :3].T
  quat = np.asarray(fd_jax.gaussians.rotmat_to_quat(jnp.asarray(rot_c2w)))
  quats = np.tile(quat, (n, 1))
  opacities = np.full((n,), 0.95)
  sh = np.zeros((n, 16, 3))
  sh[:, 0] = (rgb.reshape(-1, 3) - 0.5) / fd_jax.gaussians.SH_C0
  # Look from the first yaw step of the schedule, as the pipeline does.
  view = np.asarray(fd_jax.camera.rotate_yaw(cam, 10.0).viewmat)
  K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
  return [np.asarray(a, np.float32) for a in (means, quats, scales, opacities, sh, view, K)]


def _median_ms(fn, repeats):
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    times.append((time.perf_counter() - t0) * 1e3)
  return statistics.median(times)


def measure_peak(repeats: int = 5):
  """float32 GFLOP/s of a 2048^3 matmul and of a fused elementwise FMA chain."""
  a = jnp.asarray(np.random.default_rng(0).normal(size=(2048, 2048)), jnp.float32)
  mm = jax.jit(lambda a: a @ a)
  jax.block_until_ready(mm(a))
  matmul = 2 * 2048**3 / (_median_ms(lambda: mm(a), repeats) * 1e6)
  x = jnp.linspace(0.0, 1.0, 1 << 20, dtype=jnp.float32)
  chain = 256

  def fma(x):  # XLA fuses the chain into one loop over x; 2 flops per step.
    y = x
    for i in range(chain):
      y = y * 0.999 + (1e-3 * (i % 7))
    return y

  f = jax.jit(fma)
  jax.block_until_ready(f(x))
  elementwise = 2 * chain * x.size / (_median_ms(lambda: f(x), repeats) * 1e6)
  return dict(matmul_gflops=round(matmul, 1), fma_gflops=round(elementwise, 1))


def _pieces(args, width, height, tile_size, cap, repeats):
  """Times the compositing forward and backward on their own (same inputs)."""
  means, quats, scales, opacities, sh, viewmat, K = args
  proj = rast.project(means, quats, scales, opacities, viewmat, K, width=width,
                      height=height)
  ntx, nty = binning.tile_grid(width, height, tile_size)
  gauss_idx, loads, *_ = jax.jit(lambda p: binning.bin_gaussians(
      p, width, height, tile_size, cap.max_intersections,
      binning.round_up(cap.tile_capacity, compositing.UNROLL)))(proj)
  rgb = sh_lib.sh_to_color(3, sh, means)
  table = projection.attribute_table(proj, opacities, rgb)
  pix = compositing.pixel_grid(ntx, nty, tile_size, jnp.float32)
  fwd = jax.jit(compositing.composite)
  out = jax.block_until_ready(fwd(table, gauss_idx, pix, loads))
  cot = tuple(jnp.ones_like(o) for o in out)
  bwd = jax.jit(compositing.composite_bwd)
  # The residuals exactly as the custom VJP's forward saves them.
  _, res = jax.jit(compositing.composite_fwd)(table, gauss_idx, pix, loads)
  jax.block_until_ready(bwd(res, cot))
  steps = binning.round_up(int(jnp.max(loads)), compositing.UNROLL)
  if native.backend() == "native":  # each tile runs its own list (and stops early)
    pairs = int(jnp.sum(loads)) * tile_size * tile_size
  else:  # lock step: every tile for every slot up to the longest list
    pairs = steps * ntx * nty * tile_size * tile_size
  fwd_ms = _median_ms(lambda: fwd(table, gauss_idx, pix, loads), repeats)
  bwd_ms = _median_ms(lambda: bwd(res, cot), repeats)
  return fwd_ms, bwd_ms, pairs


def bench_scene(name: str, repeats: int, tile_size: int, peak=None):
  n, width, height = SCENES[name]
  args = rgbd_scene(width, height) if n is None else random_scene(n, width, height)
  means, quats, scales, opacities, sh, viewmat, K = (jnp.asarray(a) for a in args)
  cap = rast.plan_capacity(means, quats, scales, opacities, viewmat, K, width=width,
                           height=height, tile_size=tile_size, margin=1.1)
  plan_ms = _median_ms(lambda: rast.plan_capacity(
      means, quats, scales, opacities, viewmat, K, width=width, height=height,
      tile_size=tile_size, margin=1.1), repeats)
  kw = dict(width=width, height=height, sh_degree=3, tile_size=tile_size,
            tile_capacity=cap.tile_capacity, max_intersections=cap.max_intersections)

  def forward(means, quats, scales, opacities, sh):
    return rast.rasterize(means, quats, scales, opacities, sh, viewmat, K, **kw)

  def loss(params):
    out = forward(*params)
    return jnp.sum(out.rgb) + jnp.sum(out.alpha) + 0.1 * jnp.sum(out.depth)

  params = (means, quats, scales, opacities, sh)
  fwd = jax.jit(forward)
  grad = jax.jit(jax.grad(loss))
  t0 = time.perf_counter()
  out = jax.block_until_ready(fwd(*params))
  compile_fwd = time.perf_counter() - t0
  t0 = time.perf_counter()
  compiled_grad = grad.lower(params).compile()
  jax.block_until_ready(compiled_grad(params))
  compile_grad = time.perf_counter() - t0
  mem = compiled_grad.memory_analysis()
  xla_mb = None if mem is None else round(
      (mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes)
      / 2**20)
  fwd_ms = _median_ms(lambda: fwd(*params), repeats)
  grad_ms = _median_ms(lambda: grad(params), repeats)
  cfwd_ms, cbwd_ms, pairs = _pieces((means, quats, scales, opacities, sh, viewmat, K),
                                    width, height, tile_size, cap, repeats)
  peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
  row = dict(scene=name, gaussians=int(means.shape[0]), width=width, height=height,
             forward_ms=round(fwd_ms, 1), forward_backward_ms=round(grad_ms, 1),
             composite_fwd_ms=round(cfwd_ms, 1), composite_bwd_ms=round(cbwd_ms, 1),
             plan_capacity_ms=round(plan_ms, 1),
             compile_s=round(compile_fwd + compile_grad, 2),
             intersections=int(out.num_intersections), max_tile_load=int(out.max_tile_load),
             overflow=int(out.overflow), evaluated_pairs=pairs,
             ns_per_pair_fwd=round(cfwd_ms * 1e6 / pairs, 3),
             ns_per_pair_bwd=round(cbwd_ms * 1e6 / pairs, 3),
             xla_fwd_bwd_mb=xla_mb, peak_rss_mb=round(peak_mb))
  if peak:
    for key, ms, flops in (("fwd", cfwd_ms, FLOPS_PER_PAIR_FWD),
                           ("bwd", cbwd_ms, FLOPS_PER_PAIR_BWD)):
      gflops = pairs * flops / (ms * 1e6)
      row[f"composite_{key}_gflops"] = round(gflops, 1)
      row[f"composite_{key}_of_peak"] = round(gflops / peak["matmul_gflops"], 3)
  return row


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--scenes", default=",".join(SCENES))
  parser.add_argument("--repeats", type=int, default=7)
  parser.add_argument("--tile-size", type=int, default=rast.DEFAULT_TILE_SIZE)
  parser.add_argument("--json", action="store_true")
  parser.add_argument("--out", default="", help="also write every row to this JSON file")
  args = parser.parse_args()
  allocator.reuse_freed_memory()  # as every fd_jax program does (fd_jax/allocator.py)
  device = jax.devices()[0]
  load = os.getloadavg()[0] if hasattr(os, "getloadavg") else -1.0
  peak = measure_peak()
  header = dict(jax=jax.__version__, platform=device.platform, device=device.device_kind,
                cpu=platform.processor() or platform.machine(), cores=os.cpu_count(),
                tile=args.tile_size, kernels=native.summary(),
                allocator="reuse" if allocator.reuse_freed_memory() else "system",
                repeats=args.repeats, load_average=round(load, 2), **peak)
  print("# " + "  ".join(f"{k}={v}" for k, v in header.items()), flush=True)
  rows = []
  for name in args.scenes.split(","):
    row = bench_scene(name, args.repeats, args.tile_size, peak)
    rows.append(row)
    print(json.dumps(row) if args.json else
          "  ".join(f"{k}={v}" for k, v in row.items()), flush=True)
  if args.out:
    with open(args.out, "w", encoding="utf-8") as f:
      json.dump(dict(header, rows=rows), f, indent=1)


if __name__ == "__main__":
  main()
