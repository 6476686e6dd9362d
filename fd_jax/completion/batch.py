"""Batch completion: every photograph of a folder -> one completed scene each.

  batch.run(config, input_dir, output_dir)    # experiments/complete_folder.py

`config` is configs/complete_folder.py's: `pipeline` (configs/default.py, the settings of
every photograph; `input.image` is set per photograph) and `batch` (the executor:
`batch.executor` local or ray and its `ray_*` fields, fd_jax/executor.py). Outputs:

  OUT/{stem}/        the pipeline's workdir of photograph {stem}.{ext} (docs/outputs.md)
  OUT/batch.json     {"input_dir", "photos": {file name: {"workdir", "status", "timing_s"}}}
                     status "done" (completed by this run) or "skipped" (finished before)

Photographs are the files of `input_dir` (not its subfolders) ending in one of
`PHOTO_EXTENSIONS` (any case), in name order. A photograph whose workdir holds a finished
run (the pipeline's run marker, written when a run commits) is skipped, so a rerun after an
interruption completes only the rest; a pipeline run replaces its workdir as a whole, so
a unit retried on Ray after its worker died starts clean. Bad input (no folder, no
photographs, an unreadable image, two photographs of one stem) is a UserError naming it,
before any work.
"""

from __future__ import annotations

import dataclasses
import os
import time

import ml_collections

from fd_jax import executor as executor_lib
from fd_jax.completion import pipeline
from fd_jax.data import workdir as workdir_lib
from fd_jax.data import writers
from fd_jax.errors import UserError

__all__ = ["PHOTO_EXTENSIONS", "photographs", "PhotoUnit", "complete_photo", "run"]

PHOTO_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


def photographs(input_dir: str) -> list[str]:
  """The photograph files of `input_dir` in name order (paths); each one's header is
  read, so an unreadable image is a UserError naming it."""
  from PIL import Image  # pylint: disable=g-import-not-at-top
  if not os.path.isdir(input_dir):
    raise UserError(f"--input_dir {input_dir} is not a folder; give a folder of photographs")
  names = sorted(n for n in os.listdir(input_dir)
                 if n.lower().endswith(PHOTO_EXTENSIONS)
                 and os.path.isfile(os.path.join(input_dir, n)))
  if not names:
    raise UserError(f"--input_dir {input_dir} holds no photographs "
                    f"({', '.join(e[1:] for e in PHOTO_EXTENSIONS)})")
  stems = {}
  for n in names:
    stem = os.path.splitext(n)[0]
    if stem in stems:
      raise UserError(f"{stems[stem]} and {n} in {input_dir} would share the workdir "
                      f"{stem}; rename one")
    stems[stem] = n
    path = os.path.join(input_dir, n)
    try:
      with Image.open(path) as im:
        im.size  # pylint: disable=pointless-statement
    except OSError:
      raise UserError(f"{path} is not a readable image; remove it or convert it to "
                      "PNG/JPEG") from None
  return [os.path.join(input_dir, n) for n in names]


@dataclasses.dataclass(frozen=True)
class PhotoUnit:
  """One photograph to complete into `workdir` with `pipeline_config` (picklable)."""

  pipeline_config: ml_collections.ConfigDict
  photo: str
  workdir: str

  def __str__(self) -> str:
    return os.path.basename(self.photo)


def _finished(workdir: str) -> bool:
  return os.path.isfile(os.path.join(workdir, workdir_lib.RUN_MARKER))


# This process's renderers, one per render settings: their compiled functions carry over
# from one photograph to the next (as the evaluation's do between scenes).
_RENDERERS: dict[tuple, pipeline.Renderer] = {}


def complete_photo(unit: PhotoUnit) -> dict:
  """Completes one photograph (`pipeline.complete` with `input.image` set), unless its
  workdir holds a finished run: the task body of both executors."""
  if _finished(unit.workdir):
    return {"workdir": unit.workdir, "status": "skipped", "timing_s": None}
  t0 = time.perf_counter()
  cfg = unit.pipeline_config.copy_and_resolve_references()
  with cfg.unlocked():
    cfg.input.image = unit.photo
  r = cfg.render
  key = (r.tile_size, r.eps2d, r.capacity_margin, tuple(r.background))
  if key not in _RENDERERS:
    _RENDERERS[key] = pipeline.Renderer(cfg)
  pipeline.complete(cfg, unit.workdir, renderer=_RENDERERS[key])
  return {"workdir": unit.workdir, "status": "done",
          "timing_s": round(time.perf_counter() - t0, 2)}


def run(config, input_dir: str, output_dir: str, *, log=print) -> dict:
  """Completes every photograph of `input_dir` into `output_dir`/{stem} (module
  docstring); returns what batch.json holds."""
  settings = executor_lib.settings_from_config(config.batch, "batch")
  photos = photographs(input_dir)
  workdir_lib.check_writable_folder(output_dir, "--output_dir")
  os.makedirs(output_dir, exist_ok=True)
  units = [PhotoUnit(config.pipeline, p, os.path.join(output_dir,
                                                      os.path.splitext(os.path.basename(p))[0]))
           for p in photos]
  done = [_finished(u.workdir) for u in units]
  summary = {"input_dir": os.path.abspath(input_dir), "photos": {}}
  for u, d in zip(units, done):
    if d:
      summary["photos"][str(u)] = {"workdir": u.workdir, "status": "skipped",
                                   "timing_s": None}
  todo = [u for u, d in zip(units, done) if not d]
  log(f"{len(photos)} photograph(s) in {input_dir}: {len(todo)} to complete, "
      f"{len(photos) - len(todo)} finished before; executor {settings.executor}")
  t0, count = time.perf_counter(), [0]

  def on_result(unit, result):
    summary["photos"][str(unit)] = result
    count[0] += 1
    k, elapsed = count[0], time.perf_counter() - t0
    log(f"{unit}: {result['status']} in {result['timing_s']}s -> {unit.workdir} "
        f"({k}/{len(todo)}; elapsed {elapsed:.0f}s, ETA {elapsed / k * (len(todo) - k):.0f}s)")

  try:
    executor_lib.run_units(complete_photo, todo, settings, on_result=on_result, log=log,
                           label=str)
  finally:  # what finished is recorded even when a later photograph fails
    summary["photos"] = dict(sorted(summary["photos"].items()))
    writers.save_json(os.path.join(output_dir, "batch.json"), summary)
  return summary
