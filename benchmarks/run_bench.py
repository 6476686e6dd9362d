"""The cost of one completion: per-stage and finer timers, first and later runs, scaling.

Usage:  python benchmarks/run_bench.py [--photo astronaut] [--size 1200x680] [--runs 3]
            [--turntable] [--set KEY=VALUE ...] [--results BENCHMARKS.md]
        python benchmarks/run_bench.py --scaling 300x170,600x340,1200x680,2400x1360
            [--runs 2] [--results BENCHMARKS.md]

A scikit-image photograph centre-cropped and resized (bicubic) to `--size` as
benchmarks/fidelity_bench.py does, then `pipeline.complete` with the default config
(six poses, OpenCV Telea, no depth: a plane, colours and opacities optimised), 70 degree
field of view, `input.max_side` raised to the size's longer side, turntable off unless
`--turntable`. `--runs` runs in one process: the first compiles, the later ones reuse the
compiled programs (one `Renderer` passed to every run, as the evaluation passes one to
all its scenes: its compiled functions and capacities carry over).

Printed: metrics.json `timing_s` of each run (wall seconds), the same stages' CPU
seconds (user + system of the process, every thread: robust to a loaded machine) (the stages of `fd_jax.completion.callbacks`),
finer timers (wrapped here around library functions; the library is not changed):
`observe` (render + masks + re-projection at a pose), `telea` (the inpainter),
`depth fill` (the rendered depth completed into the hole), `predict` / `place` (lift),
`plan` (capacity planning on the host), `fit steps` (the jitted optimiser steps) and
`fit setup` (the rest of `stages.fit`: stacking frames, the scene copy, Adam's init),
each in wall and CPU seconds,
`other renders` (`Renderer` calls outside observe: R0's coverage, outputs, metrics); the process's CPU
seconds (user + system) per run; and the medians over the runs after the first.

`--scaling`: one fresh process per size (so the peak RSS, `ru_maxrss`, is that size's
alone), `--runs` runs each; a table of first / later totals, CPU seconds, peak RSS and
seconds per megapixel.

`--results FILE` writes the table(s), with the date, commit, load average and command,
between the `run_bench` markers of FILE (BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import results_block  # pylint: disable=wrong-import-position

BEGIN, END = "<!-- run_bench:begin -->", "<!-- run_bench:end -->"
SCALING_BEGIN, SCALING_END = "<!-- run_bench_scaling:begin -->", "<!-- run_bench_scaling:end -->"
FINE = ("observe", "telea", "depth fill", "predict", "place", "plan", "fit setup",
        "fit steps", "other renders")


class Timers:
  """Seconds per name, accumulated by `wrap`ped functions (results blocked on)."""

  def __init__(self):
    self.seconds = dict.fromkeys(FINE, 0.0)
    self.cpu = dict.fromkeys(FINE, 0.0)
    self.active = []

  def wrap(self, name, fn):
    import jax  # pylint: disable=import-outside-toplevel

    @functools.wraps(fn)
    def timed(*args, **kwargs):
      t, cpu = time.perf_counter(), _cpu_seconds()
      self.active.append(name)
      try:
        out = fn(*args, **kwargs)
        jax.block_until_ready(out)
        return out
      finally:
        self.active.pop()
        self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t
        self.cpu[name] = self.cpu.get(name, 0.0) + _cpu_seconds() - cpu
    return timed


def _instrument(timers: Timers):
  """Wraps the library functions the fine timers measure (module attributes the
  pipeline looks up at call time)."""
  from fd_jax.backends import basic  # pylint: disable=import-outside-toplevel
  from fd_jax.completion import renderer as renderer_lib  # pylint: disable=import-outside-toplevel
  from fd_jax.completion import stages  # pylint: disable=import-outside-toplevel
  from fd_jax.completion import predictor  # pylint: disable=import-outside-toplevel

  stages.observe = timers.wrap("observe", stages.observe)
  basic.OpenCVInpainter.__call__ = timers.wrap("telea", basic.OpenCVInpainter.__call__)
  basic.RenderedDepth.__call__ = timers.wrap("depth fill", basic.RenderedDepth.__call__)
  stages._place_jit = timers.wrap("place", stages._place_jit)  # pylint: disable=protected-access
  predictor.GeometricPredictor.__call__ = timers.wrap(
      "predict", predictor.GeometricPredictor.__call__)
  cls = renderer_lib.Renderer
  cls.capacity = timers.wrap("plan", cls.capacity)
  original_call, original_step = cls.__call__, cls.optimise_step

  def call(self, scene, cam):
    if timers.active:  # inside observe / another timer: counted there
      return original_call(self, scene, cam)
    return timers.wrap("other renders", original_call)(self, scene, cam)

  def optimise_step(self, settings, K):
    optimiser, step = original_step(self, settings, K)
    return optimiser, timers.wrap("fit steps", step)

  cls.__call__, cls.optimise_step = call, optimise_step
  original_fit = stages.fit

  def fit(*args, **kwargs):
    before, before_cpu = dict(timers.seconds), dict(timers.cpu)
    t, cpu = time.perf_counter(), _cpu_seconds()
    out = timers.wrap("_fit", original_fit)(*args, **kwargs)
    inner = sum(timers.seconds[k] - before[k] for k in ("plan", "fit steps"))
    timers.seconds["fit setup"] += time.perf_counter() - t - inner
    inner = sum(timers.cpu[k] - before_cpu[k] for k in ("plan", "fit steps"))
    timers.cpu["fit setup"] += _cpu_seconds() - cpu - inner
    return out

  stages.fit = fit


class StageCPU:
  """A callback: CPU seconds per stage of `callbacks.STAGES`, as `callbacks.Timer` counts
  wall seconds (from the event that starts a stage to the one that ends it), with the
  `OutputWriter`'s own CPU time counted as `outputs` (wrapped by `install`)."""

  def __init__(self):
    from fd_jax.completion import callbacks  # pylint: disable=import-outside-toplevel
    self.ends = callbacks.ENDS
    self.cpu = dict.fromkeys(callbacks.STAGES, 0.0)
    self.writer_cpu, self._mark, self._writer_mark = 0.0, _cpu_seconds(), 0.0

  def install(self):
    from fd_jax.completion import callbacks  # pylint: disable=import-outside-toplevel
    original = callbacks.OutputWriter.__call__

    def call(writer, event):
      cpu = _cpu_seconds()
      try:
        return original(writer, event)
      finally:
        self.writer_cpu += _cpu_seconds() - cpu
    callbacks.OutputWriter.__call__ = call

  def __call__(self, event):
    from fd_jax.completion import events  # pylint: disable=import-outside-toplevel
    if isinstance(event, events.Message):  # from inside a stage (as callbacks.Timer)
      return
    now = _cpu_seconds()
    writer = self.writer_cpu - self._writer_mark
    name = self.ends.get(type(event))
    if name:
      self.cpu[name] += now - self._mark - writer
    self.cpu["outputs"] += writer
    self._mark, self._writer_mark = now, self.writer_cpu


def _cpu_seconds() -> float:
  r = resource.getrusage(resource.RUSAGE_SELF)
  return r.ru_utime + r.ru_stime


def _config(args, image_path, width, height):
  from configs import default  # pylint: disable=import-outside-toplevel
  import fidelity_bench  # pylint: disable=import-outside-toplevel
  c = default.get_config()
  c.input.image, c.input.hfov_deg = image_path, 70.0
  c.input.max_side = max(width, height, int(c.input.max_side))
  c.output.turntable = bool(args.turntable)
  fidelity_bench.apply_sets(c, args.set)
  return c


def measure(args, width: int, height: int) -> list[dict]:
  """`args.runs` completions of the photo at width x height in this process."""
  import fidelity_bench  # pylint: disable=import-outside-toplevel
  from fd_jax import allocator  # pylint: disable=import-outside-toplevel
  from fd_jax.completion import pipeline  # pylint: disable=import-outside-toplevel
  from fd_jax.data import writers  # pylint: disable=import-outside-toplevel
  allocator.reuse_freed_memory()
  timers = Timers()
  _instrument(timers)
  stage_cpu = StageCPU()
  stage_cpu.install()
  runs, renderer = [], None
  with tempfile.TemporaryDirectory() as tmp:
    path = os.path.join(tmp, f"{args.photo}.png")
    writers.save_png(path, fidelity_bench.resized(fidelity_bench.photo(args.photo), width,
                                                  height))
    for r in range(args.runs):
      c = _config(args, path, width, height)
      for k in timers.seconds:
        timers.seconds[k] = timers.cpu[k] = 0.0
      stage_cpu.__init__()
      cpu, t = _cpu_seconds(), time.perf_counter()
      renderer = renderer or pipeline.Renderer(c)
      done = pipeline.complete(c, os.path.join(tmp, f"run{r}"), renderer=renderer,
                               callbacks=[stage_cpu])
      wall = time.perf_counter() - t
      runs.append({"wall": wall, "cpu": _cpu_seconds() - cpu,
                   "timing": dict(done.metrics["timing_s"]),
                   "fine": {k: timers.seconds[k] for k in FINE},
                   "fine_cpu": {k: timers.cpu[k] for k in FINE},
                   "stage_cpu": dict(stage_cpu.cpu),
                   "gaussians": int(done.scene.valid.sum()),
                   "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024})
      print(f"# run {r + 1}/{args.runs}: {wall:.1f} s wall, {runs[-1]['cpu']:.1f} s CPU, "
            f"{runs[-1]['gaussians']} Gaussians", file=sys.stderr, flush=True)
  return runs


def _median(values):
  return statistics.median(values) if values else float("nan")


def profile_table(runs: list[dict]) -> list[str]:
  """One column per run, then the median of the runs after the first."""
  later = runs[1:]
  head = ["| | " + " | ".join(["first run"] + [f"run {i + 2}" for i in range(len(later))])
          + (" | median after first |" if later else " |"),
          "| --- | " + " | ".join("---:" for _ in runs) + (" | ---: |" if later else " |")]

  def row(label, get):
    vals = [get(r) for r in runs]
    cells = [f"{v:.2f}" for v in vals]
    if later:
      cells.append(f"**{_median(vals[1:]):.2f}**")
    return f"| {label} | " + " | ".join(cells) + " |"

  stages_ = [k for k in runs[0]["timing"] if k != "total"]
  lines = head + [row("wall s (pipeline.complete)", lambda r: r["wall"]),
                  row("CPU s (user + system)", lambda r: r["cpu"]),
                  row("timing_s total", lambda r: r["timing"]["total"])]
  lines += [row(f"stage: {k}", lambda r, k=k: r["timing"][k]) for k in stages_]
  lines += [row(f"  within: {k}", lambda r, k=k: r["fine"][k]) for k in FINE]
  lines += [row(f"CPU s, stage: {k}", lambda r, k=k: r["stage_cpu"][k]) for k in stages_]
  lines += [row(f"CPU s, within: {k}", lambda r, k=k: r["fine_cpu"][k]) for k in FINE]
  return lines


def scaling(args) -> list[str]:
  table = ["| size | megapixels | Gaussians | first run s | later run s | first CPU s | "
           "later CPU s | peak RSS MB | later CPU s per MP | later render / inpaint / "
           "optimise / outputs CPU s |",
           "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
  for size in args.scaling.split(","):
    w, h = (int(v) for v in size.lower().split("x"))
    cmd = [sys.executable, os.path.abspath(__file__), "--size", size, "--runs",
           str(args.runs), "--photo", args.photo, "--json", "-"]
    cmd += ["--turntable"] if args.turntable else []
    cmd += ["--set", *args.set] if args.set else []
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode:
      sys.stderr.write(out.stderr)
      table.append(f"| {size} | {w * h / 1e6:.2f} | failed (exit {out.returncode}) | | | | | | |")
      continue
    runs = json.loads(out.stdout.strip().splitlines()[-1])
    last = runs[-1] if len(runs) > 1 else runs[0]
    later = runs[1:] or runs
    wall = _median([r["timing"]["total"] for r in later])
    cpu = _median([r["cpu"] for r in later])
    t = last["stage_cpu"]
    table.append(
        f"| {size} | {w * h / 1e6:.2f} | {last['gaussians']:,} | "
        f"{runs[0]['timing']['total']:.1f} | {wall:.1f} | {runs[0]['cpu']:.1f} | {cpu:.1f} | "
        f"{max(r['rss_mb'] for r in runs):,.0f} | {cpu / (w * h / 1e6):.1f} | "
        f"{t['render']:.1f} / {t['inpaint']:.1f} / {t['optimise']:.1f} / {t['outputs']:.1f} |")
    print(table[-1], flush=True)
  return table


def write_results(path: str, begin: str, end: str, lines: list[str]) -> None:
  results_block.write(path, begin, end, lines, program="run_bench.py", load=True)


def main():
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--photo", default="astronaut",
                      help="a photograph of benchmarks/fidelity_bench.py's PHOTOS")
  parser.add_argument("--size", default="1200x680", metavar="WxH")
  parser.add_argument("--runs", type=int, default=4,
                      help="runs in one process: the first compiles (default 4: medians of 3)")
  parser.add_argument("--turntable", action="store_true", help="write the turntable video too")
  parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                      help="config overrides, e.g. optimise.iters=5")
  parser.add_argument("--scaling", default="", metavar="WxH,...",
                      help="one fresh process per size; a table of time, CPU and peak RSS")
  parser.add_argument("--json", default="", metavar="FILE",
                      help="also write the runs as JSON ('-': the last stdout line)")
  parser.add_argument("--results", default="", metavar="FILE",
                      help="write the table into FILE's run_bench block (BENCHMARKS.md)")
  args = parser.parse_args()
  if args.results and not os.path.isfile(args.results):
    parser.error(f"--results {args.results}: no such file")
  if args.scaling:
    table = scaling(args)
    if args.results:
      write_results(args.results, SCALING_BEGIN, SCALING_END, table)
    return
  w, h = (int(v) for v in args.size.lower().split("x"))
  runs = measure(args, w, h)
  if args.json == "-":
    print(json.dumps(runs))
    return
  if args.json:
    with open(args.json, "w", encoding="utf-8") as f:
      json.dump(runs, f)
  table = profile_table(runs)
  print("\n".join(table))
  if args.results:
    write_results(args.results, BEGIN, END, table)


if __name__ == "__main__":
  with contextlib.suppress(KeyboardInterrupt):
    main()
