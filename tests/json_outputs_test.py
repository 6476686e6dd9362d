"""Every JSON a smoke run and a smoke evaluation write is strict JSON (no NaN / Infinity)."""

import glob
import json
import os
import subprocess
import sys

import pytest

from fd_jax.data import replica
from fd_jax.data import workdir as workdir_lib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _strict(path):
  def refuse(name):
    raise ValueError(f"{path}: non-standard JSON constant {name}")
  with open(path, encoding="utf-8") as f:
    return json.loads(f.read(), parse_constant=refuse)


def _all_json(folder):
  paths = sorted(glob.glob(os.path.join(folder, "**", "*.json"), recursive=True)
                 + glob.glob(os.path.join(folder, "**", ".*.json"), recursive=True))
  assert paths
  return {os.path.relpath(p, folder): _strict(p) for p in paths}


def _walk_numbers(obj):
  if isinstance(obj, dict):
    for v in obj.values():
      yield from _walk_numbers(v)
  elif isinstance(obj, list):
    for v in obj:
      yield from _walk_numbers(v)
  elif isinstance(obj, float):
    yield obj


@pytest.mark.slow
def test_smoke_run_writes_strict_json_and_h264(tmp_path):
  w = tmp_path / "run"
  proc = subprocess.run([sys.executable, os.path.join(ROOT, "experiments", "complete_scene.py"),
                         "--config=configs/default.py:smoke", f"--workdir={w}"],
                        capture_output=True, text=True, cwd=str(tmp_path), timeout=900)
  assert proc.returncode == 0, proc.stderr[-3000:]
  docs = _all_json(str(w))
  assert {"config.json", "metrics.json", workdir_lib.RUN_MARKER} <= set(docs)
  assert all(abs(x) < 1e300 for d in docs.values() for x in _walk_numbers(d))
  # Pose 0 has no hole: its psnr_hole is null, not NaN.
  assert docs["metrics.json"]["angles"]["0"]["psnr_hole"] is None
  assert docs["metrics.json"]["angles"]["10"]["psnr_hole"] is not None
  imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
  reader = imageio_ffmpeg.read_frames(str(w / "turntable.mp4"))
  assert next(reader)["codec"].startswith("h264")
  reader.close()


@pytest.mark.slow
def test_smoke_evaluation_writes_strict_json(tmp_path):
  data = tmp_path / "data"
  replica.write_synthetic_suite(str(data), [7, 8], width=120, height=68, supersample=1)
  w = tmp_path / "eval"
  proc = subprocess.run(
      [sys.executable, os.path.join(ROOT, "experiments", "evaluate.py"),
       "--config=configs/eval_replica20.py:smoke", f"--workdir={w}",
       f"--config.data.root={data}", "--config.methods=flashdreamer,flash3d_only",
       "--config.pipeline.input.width=64", "--config.pipeline.input.height=36",
       "--config.eval.angles=(-10,20)", "--config.pipeline.schedule.angles=(20,-10)",
       "--config.metrics.fid_extractor="],
      capture_output=True, text=True, cwd=str(tmp_path), timeout=900)
  assert proc.returncode == 0, proc.stderr[-3000:]
  docs = _all_json(str(w))
  assert "table.json" in docs and "records/flashdreamer/7.json" in docs
  assert "runs/flashdreamer/8/metrics.json" in docs
