"""Rasterizer benchmark: median forward and forward+backward times after compilation.

Usage:  python benchmarks/rasterize_bench.py [--repeats 7] [--scenes 2k_128,...] [--markdown]

Scenes (issue #2): random Gaussians with z ~ U[2, 6], x, y ~ U[-0.6 z, 0.6 z], scales
log-uniform in [0.02, 0.15], quats ~ N(0, 1), opacity sigmoid(N(0, 1)), SH degree 3
with coefficients 0.3 N(0, 1); fx = fy = 1.2 W, cx = W / 2, cy = H / 2; viewmat the
identity rotation with translation (0.1, -0.05, 0.2). The `rgbd_320x576` scene is one
Gaussian per pixel unprojected from an RGB-D image of the embedded synthetic room,
the shape the pipeline renders at its working size.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import fd_jax
from fd_jax.render import rasterizer as rast

SCENES = {
    "2k_128": (2_000, 128, 128),
    "2k_256": (2_000, 256, 256),
    "10k_256": (10_000, 256, 256),
    "100k_256": (100_000, 256, 256),
    "rgbd_320x576": (None, 576, 320),
}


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
  quat = np.asarray(fd_jax.render.gaussians.rotmat_to_quat(jnp.asarray(rot_c2w)))
  quats = np.tile(quat, (n, 1))
  opacities = np.full((n,), 0.95)
  sh = np.zeros((n, 16, 3))
  sh[:, 0] = (rgb.reshape(-1, 3) - 0.5) / fd_jax.render.gaussians.SH_C0
  # Look from the first yaw step of the schedule, as the pipeline does.
  view = np.asarray(fd_jax.render.camera.rotate_yaw(cam, 10.0).viewmat)
  K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
  return [np.asarray(a, np.float32) for a in (means, quats, scales, opacities, sh, view, K)]


def _median_ms(fn, repeats):
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    times.append((time.perf_counter() - t0) * 1e3)
  return statistics.median(times)


def bench_scene(name: str, repeats: int, tile_size: int):
  n, width, height = SCENES[name]
  args = rgbd_scene(width, height) if n is None else random_scene(n, width, height)
  means, quats, scales, opacities, sh, viewmat, K = (jnp.asarray(a) for a in args)
  cap = rast.plan_capacity(means, quats, scales, opacities, viewmat, K, width=width,
                           height=height, tile_size=tile_size, margin=1.1)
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
  jax.block_until_ready(grad(params))
  compile_grad = time.perf_counter() - t0
  fwd_ms = _median_ms(lambda: fwd(*params), repeats)
  grad_ms = _median_ms(lambda: grad(params), repeats)
  peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
  return dict(scene=name, gaussians=int(means.shape[0]), width=width, height=height,
              forward_ms=round(fwd_ms, 1), forward_backward_ms=round(grad_ms, 1),
              compile_s=round(compile_fwd + compile_grad, 2),
              intersections=int(out.num_intersections), max_tile_load=int(out.max_tile_load),
              overflow=int(out.overflow), peak_rss_mb=round(peak_mb))


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--scenes", default=",".join(SCENES))
  parser.add_argument("--repeats", type=int, default=7)
  parser.add_argument("--tile-size", type=int, default=rast.DEFAULT_TILE_SIZE)
  parser.add_argument("--json", action="store_true")
  args = parser.parse_args()
  print(f"# jax {jax.__version__} on {jax.devices()[0].platform}, {platform.processor() or platform.machine()}, "
        f"tile {args.tile_size}, median of {args.repeats}")
  for name in args.scenes.split(","):
    row = bench_scene(name, args.repeats, args.tile_size)
    print(json.dumps(row) if args.json else
          "  ".join(f"{k}={v}" for k, v in row.items()), flush=True)


if __name__ == "__main__":
  main()
