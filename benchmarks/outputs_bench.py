"""Disk and time of a run's outputs: the workdir's size by file kind, and what writing it costs.

Usage:  python benchmarks/outputs_bench.py [--photo astronaut] [--size 1200x680]
            [--set output.step_scenes=all ...] [--keep DIR] [--results docs/results.md]

Runs the default pipeline (as `benchmarks/fidelity_bench.py` feeds a photograph: the
scikit-image photo centre-cropped and resized to `--size`, 70 degree horizontal field of
view, no depth, OpenCV Telea) into a fresh workdir, then prints two tables:

  - the workdir's size by kind (`du`-style: the bytes of its files, MiB), and the total;
  - the outputs stage per kind of output: wall and CPU seconds (`time.process_time`, all
    threads of the process) spent in each writer (PNG, npz, PLY, video encoding, ...),
    and the outputs stage's wall time from metrics.json (`timing_s.outputs`: what the
    run waited for, not what a background writer overlapped with the next stage).

Per-output figures come from wrapping the writer functions (`fd_jax.data.writers`,
`fd_jax.splatting.ply.write_ply`, `fd_jax.completion.outputs`) in timers; "final views"
is `write_final` less the writers it called (the renders at the evaluation poses, the
metrics, the contact sheet's assembly). With a background writer the wrapped calls run
on its thread, overlapping the next stage: their wall seconds are not the run's, and
their CPU seconds are that thread's own (`time.thread_time`). `--results FILE` writes
both tables, with the date, commit and command, between the `outputs_bench` markers of
FILE (docs/results.md).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import functools
import json
import os
import sys
import tempfile
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import results_block  # pylint: disable=wrong-import-position

import fidelity_bench  # pylint: disable=wrong-import-position
from configs import default  # pylint: disable=wrong-import-position
from fd_jax import allocator  # pylint: disable=wrong-import-position
from fd_jax.completion import outputs, path_video, pipeline  # pylint: disable=wrong-import-position
from fd_jax.data import writers  # pylint: disable=wrong-import-position
from fd_jax.splatting import ply  # pylint: disable=wrong-import-position

BEGIN, END = "<!-- outputs_bench:begin -->", "<!-- outputs_bench:end -->"
MIB = 1024.0 * 1024.0


def kind_of(rel: str) -> str:
  """The table row of a workdir file (relative path)."""
  if rel.startswith("scenes/"):
    return "scenes/ (per step)"
  if rel.startswith("steps/"):
    return "steps/*.png"
  if rel.startswith("views/"):
    return "views/*.png"
  return rel


def sizes(workdir: str) -> dict:
  out = collections.Counter()
  for folder, _, files in os.walk(workdir):
    for name in files:
      path = os.path.join(folder, name)
      out[kind_of(os.path.relpath(path, workdir))] += os.path.getsize(path)
  return dict(out)


class Timers:
  """Wall and CPU seconds per label, of wrapped functions (nested calls: innermost).

  CPU seconds: on the main thread the process's (`time.process_time`: the renders run on
  XLA's and the native kernels' threads); on another thread (the background writer) that
  thread's own (`time.thread_time`), since the main thread works meanwhile."""

  def __init__(self):
    self.wall, self.cpu = collections.Counter(), collections.Counter()
    self._local = threading.local()
    self._lock = threading.Lock()

  @contextlib.contextmanager
  def timed(self, label):
    main = threading.current_thread() is threading.main_thread()
    clock = time.process_time if main else time.thread_time
    stack = self._local.__dict__.setdefault("stack", [])
    t, c = time.perf_counter(), clock()
    stack.append([0.0, 0.0])
    try:
      yield
    finally:
      inner_w, inner_c = stack.pop()
      dw, dc = time.perf_counter() - t, clock() - c
      with self._lock:
        self.wall[label] += dw - inner_w
        self.cpu[label] += dc - inner_c
      if stack:
        stack[-1][0] += dw
        stack[-1][1] += dc

  def wrap(self, module, name, label):
    fn = getattr(module, name)

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
      lab = label(*args, **kwargs) if callable(label) else label
      with self.timed(lab):
        return fn(*args, **kwargs)

    setattr(module, name, wrapped)


def instrument() -> Timers:
  t = Timers()
  t.wrap(writers, "save_png", lambda path, *a, **k: "png " + (
      "steps/" if "/steps/" in path else "views/" if "/views/" in path
      else os.path.basename(path)))
  t.wrap(writers, "save_npz", lambda path, *a, **k: "npz " + (
      "scenes/" if "/scenes/" in path else os.path.basename(path)))
  t.wrap(writers, "save_mp4", lambda path, *a, **k: "encode " + os.path.basename(path))
  t.wrap(writers, "save_gif", lambda path, *a, **k: "encode " + os.path.basename(path))
  t.wrap(writers, "save_json", lambda path, *a, **k: "json")
  t.wrap(ply, "write_ply", "ply scene.ply")
  t.wrap(outputs, "write_start", "start (rest)")
  t.wrap(outputs, "write_step", "steps (rest)")
  t.wrap(outputs, "write_final", "final views, metrics (rest)")
  t.wrap(outputs, "_turntable", "turntable renders")
  t.wrap(path_video, "write_path_video", "path video renders")
  return t


def write_results(path: str, lines: list[str]) -> None:
  results_block.write(path, BEGIN, END, lines, program="outputs_bench.py")


def main():
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--photo", default="astronaut", choices=fidelity_bench.PHOTOS)
  parser.add_argument("--size", default="1200x680", metavar="WxH")
  parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                      help="config overrides, e.g. output.turntable=False")
  parser.add_argument("--keep", default="", metavar="DIR",
                      help="write the run's workdir here (kept) instead of a temp folder")
  parser.add_argument("--results", default="", metavar="FILE")
  args = parser.parse_args()
  allocator.reuse_freed_memory()
  timers = instrument()
  with tempfile.TemporaryDirectory() as tmp:
    image = fidelity_bench.resized(fidelity_bench.photo(args.photo),
                                   *(int(v) for v in args.size.lower().split("x")))
    path = os.path.join(tmp, f"{args.photo}.png")
    writers.save_png(path, image)
    timers.wall.clear()
    timers.cpu.clear()
    c = default.get_config()
    c.input.image, c.input.hfov_deg, c.input.max_side = path, 70.0, 0
    fidelity_bench.apply_sets(c, args.set)
    workdir = args.keep or os.path.join(tmp, "run")
    t, cpu = time.perf_counter(), time.process_time()
    done = pipeline.complete(c, workdir, overwrite=bool(args.keep))
    wall, cpu = time.perf_counter() - t, time.process_time() - cpu
    by_kind = sizes(workdir)
  lines = [f"{args.photo} at {args.size}, {done.metrics['num_gaussians']} Gaussians; run "
           f"{wall:.1f} s wall, {cpu:.1f} s CPU; timing_s: "
           + json.dumps(done.metrics["timing_s"]), "",
           "| workdir file(s) | MiB |", "| --- | ---: |"]
  for k, v in sorted(by_kind.items(), key=lambda kv: -kv[1]):
    lines.append(f"| {k} | {v / MIB:.1f} |")
  lines += [f"| **total** | **{sum(by_kind.values()) / MIB:.1f}** |", "",
            "| output | wall s | CPU s |", "| --- | ---: | ---: |"]
  for k in sorted(timers.wall, key=lambda k: -timers.cpu[k]):
    lines.append(f"| {k} | {timers.wall[k]:.2f} | {timers.cpu[k]:.2f} |")
  lines.append(f"| **sum** | **{sum(timers.wall.values()):.2f}** | "
               f"**{sum(timers.cpu.values()):.2f}** |")
  lines.append(f"| outputs stage (metrics.json) | {done.metrics['timing_s']['outputs']:.2f} | |")
  print("\n".join(lines))
  if args.results:
    write_results(args.results, lines)


if __name__ == "__main__":
  main()
