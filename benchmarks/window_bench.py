"""One windowed Adam step of the merge optimisation on a full-resolution scene.

Usage:  python benchmarks/window_bench.py [--size 1200x680] [--frames 2] [--repeats 3]
            [--modes frame_caps,window_caps,window_visible,window_visible_geometry]

The scene is R0 of the motorcycle photograph (scikit-image) at --size, as the default
config builds it (two Gaussians per pixel, constant depth, 70 degree hfov); --frames
frames at yaw 0, +-10, ... are rendered per step in the default windows
(`optimise.crop_pixels`). Modes:
  frame_caps               capacities of the whole frame (what the step used before)
  window_caps              capacities planned for the windows (`plan_capacity(window=)`)
  window_visible           + `max_visible`: only the Gaussians that touch a window sorted
  window_visible_geometry  the same with means, rotations and scales trained too
Every mode but the last trains colours and opacities only (the default with no depth).
Prints the capacities and the median step time after the first (compiling) step.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

import fidelity_bench  # pylint: disable=wrong-import-position
from configs import default  # pylint: disable=wrong-import-position
from fd_jax import allocator  # pylint: disable=wrong-import-position
from fd_jax.splatting import native  # pylint: disable=wrong-import-position
from fd_jax.completion import optimise, stages  # pylint: disable=wrong-import-position
from fd_jax.completion.renderer import Renderer  # pylint: disable=wrong-import-position
from fd_jax.data import inputs  # pylint: disable=wrong-import-position
from fd_jax.data import writers  # pylint: disable=wrong-import-position
from fd_jax.splatting import camera as camera_lib  # pylint: disable=wrong-import-position
from fd_jax.splatting import gaussians as gs  # pylint: disable=wrong-import-position

MODES = ("frame_caps", "window_caps", "window_visible", "window_visible_geometry")


def main():
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--size", default="1200x680", metavar="WxH")
  parser.add_argument("--frames", type=int, default=2)
  parser.add_argument("--repeats", type=int, default=3)
  parser.add_argument("--modes", default=",".join(MODES))
  args = parser.parse_args()
  allocator.reuse_freed_memory()  # as every fd_jax program does (fd_jax/allocator.py)
  print(f"# rasterizer: {native.summary()}", flush=True)
  width, height = (int(v) for v in args.size.lower().split("x"))
  image = fidelity_bench.resized(fidelity_bench.photo("motorcycle"), width, height)
  with tempfile.TemporaryDirectory() as tmp:
    path = os.path.join(tmp, "motorcycle.png")
    writers.save_png(path, image)
    c = default.get_config()
    c.input.image, c.input.hfov_deg = path, 70.0
    view = inputs.load_input(c.input, [])
    scene, _ = stages.initial_scene(c, view, stages.make_predictor(c))
  renderer = Renderer(c)
  cam = view.camera
  yaws = [0.0] + [s * a for a in (10.0, 20.0, 30.0) for s in (1, -1)]
  cams = [camera_lib.rotate_yaw(cam, a) for a in yaws[:args.frames]]
  crop = optimise.crop_size(cam.width, cam.height, int(c.optimise.crop_pixels),
                            renderer.tile_size)
  print(f"# {gs.num_valid(scene)} Gaussians, {width}x{height}, {len(cams)} frames per step, "
        f"windows {crop[0]}x{crop[1]}, jax {jax.__version__}", flush=True)
  frames = optimise.Frames(
      jnp.asarray(np.stack([image] * len(cams))),
      jnp.asarray(np.stack([np.asarray(x.viewmat) for x in cams])),
      jnp.ones(len(cams)), jnp.int32(-1), jnp.full((len(cams), 2), -1.0))
  o = c.optimise
  for mode in [m.strip() for m in args.modes.split(",") if m.strip()]:
    if mode not in MODES:
      parser.error(f"unknown mode {mode!r}; choose from {', '.join(MODES)}")
    geometry = mode.endswith("geometry")
    # No window when the frame is at most optimise.crop_pixels (crop (0, 0)), as in fit.
    cap = renderer.capacity(scene, cams,
                            window=crop if crop[0] and mode != "frame_caps" else None)
    settings = optimise.OptimiseSettings(
        lrs=stages.learning_rates(o, geometry),
        width=cam.width, height=cam.height, tile_size=renderer.tile_size,
        eps2d=renderer.eps2d, tile_capacity=cap.tile_capacity,
        max_intersections=cap.max_intersections, frames_per_iter=0,
        background=renderer.background, crop_width=crop[0], crop_height=crop[1],
        max_visible=cap.max_visible if "visible" in mode else 0,
        loss=o.loss, optimizer=o.optimizer, ssim_weight=o.ssim_weight)
    optimiser, step = optimise.make_optimise_step(settings, cam.K)
    s = jax.tree_util.tree_map(jnp.copy, scene)
    state = optimiser.init(optimise.trainable(s))
    times = []
    for i in range(args.repeats + 1):
      t = time.perf_counter()
      s, state, aux = step(s, state, frames, jax.random.key(i))
      jax.block_until_ready(aux["loss"])
      times.append(time.perf_counter() - t)
    print(f"{mode}: step {np.median(times[1:]):.2f} s (first {times[0]:.1f} s), "
          f"max_intersections {settings.max_intersections}, tile_capacity "
          f"{settings.tile_capacity}, max_visible {settings.max_visible or 'all'}, "
          f"overflow {int(aux['overflow'])}", flush=True)


if __name__ == "__main__":
  main()
