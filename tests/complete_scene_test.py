"""End-to-end runs of experiments/complete_scene.py (the absl program) and its errors."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PROGRAM = os.path.join(ROOT, "experiments", "complete_scene.py")


def run_program(workdir, *overrides, variant="smoke"):
  cmd = [sys.executable, PROGRAM, f"--config={ROOT}/configs/default.py:{variant}",
         f"--workdir={workdir}", *overrides]
  return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600)


@pytest.mark.slow
def test_smoke_run_writes_every_output(tmp_path):
  workdir = tmp_path / "run"
  proc = run_program(workdir, "--config.schedule.angles=(10,)")
  assert proc.returncode == 0, proc.stderr[-2000:]
  for name in ("config.json", "caption.txt", "scene.ply", "scene.npz", "metrics.json",
               "log.txt", "contact_sheet.png", "turntable.mp4", "views/+00.png",
               "views/+10.png", "steps/01_+10_render.png", "steps/01_+10_mask.png",
               "steps/01_+10_inpainted.png"):
    assert (workdir / name).is_file(), name
  metrics = json.loads((workdir / "metrics.json").read_text())
  entry = metrics["angles"]["10"]
  assert entry["coverage_after"] == pytest.approx(1.0)
  assert entry["coverage_before"] < 0.95
  assert np.isfinite(entry["psnr"]) and entry["psnr"] > 12
  assert set(metrics["timing_s"]) >= {"predict", "render", "inpaint", "optimise", "total"}
  assert not [p for p in os.listdir(tmp_path) if "partial" in p]


def _image(tmp_path, name="img.png", size=(64, 48)):
  path = tmp_path / name
  Image.fromarray(np.random.default_rng(0).integers(0, 255, (*size[::-1], 3), np.uint8)).save(path)
  return path


@pytest.mark.slow
def test_replica_layout_run_with_a_backward_pose(tmp_path):
  from fd_jax.data import replica  # pylint: disable=g-import-not-at-top
  data = tmp_path / "replica"
  replica.write_synthetic_suite(str(data), [2], width=192, height=108, supersample=1)
  workdir = tmp_path / "run"
  proc = run_program(workdir, f"--config.input.dataset={data}", "--config.input.scene=2",
                     "--config.caption.backend=mapping", "--config.schedule.angles=(-10,)",
                     "--config.input.crop_multiple=4",  # 192x108 kept whole: no 1.7x squash
                     "--config.schedule.backward=0.2")
  assert proc.returncode == 0, proc.stderr[-2000:]
  metrics = json.loads((workdir / "metrics.json").read_text())
  assert set(metrics["angles"]) == {"-10", "0", "back0.2"}
  assert np.isfinite(metrics["angles"]["-10"]["psnr"])  # ground truth from gt/-10/2_3.jpg
  assert "psnr" not in metrics["angles"]["back0.2"]  # the layout has no backward views
  assert metrics["angles"]["back0.2"]["coverage_after"] == pytest.approx(1.0)
  from fd_jax.data import synthetic  # pylint: disable=g-import-not-at-top
  assert (workdir / "caption.txt").read_text().strip() == synthetic.describe(
      synthetic.make_room(2))  # from the layout's image_prompt_mapping.json
  for name in ("views/back0.2.png", "steps/02_back0.2_inpainted.png", "views/-10.png"):
    assert (workdir / name).is_file(), name


@pytest.mark.parametrize("case", [
    "missing_image", "not_an_image", "depth_wrong_shape", "depth_nan", "bad_intrinsics",
    "angle_out_of_range", "empty_schedule", "unknown_backend", "unwritable_workdir",
    "unknown_preset", "zero_depth", "dataset_missing_gt", "truncated_jpeg",
    "depth_millimetres", "tiny_image", "squashed_aspect", "foreign_workdir",
])
def test_bad_input_is_one_line_error_exit_2_no_outputs(tmp_path, case):
  img = _image(tmp_path)
  depth = tmp_path / "d.npy"
  np.save(depth, np.full((48, 64), 2.0, np.float32))
  args = [f"--config.input.image={img}", f"--config.input.depth={depth}"]
  workdir = tmp_path / "out"
  if case == "missing_image":
    args[0] = f"--config.input.image={tmp_path / 'nope.png'}"
  elif case == "not_an_image":
    (tmp_path / "x.png").write_text("hello")
    args[0] = f"--config.input.image={tmp_path / 'x.png'}"
  elif case == "depth_wrong_shape":
    np.save(depth, np.ones((10, 10), np.float32))
  elif case == "depth_nan":
    bad = np.full((48, 64), 2.0, np.float32)
    bad[3, 4] = np.nan
    np.save(depth, bad)
  elif case == "bad_intrinsics":
    args.append("--config.input.cx=500")
    args.append("--config.input.fx=50")
  elif case == "angle_out_of_range":
    args.append("--config.schedule.angles=(10,95)")
  elif case == "empty_schedule":
    args.append("--config.schedule.angles=()")
  elif case == "unknown_backend":
    args.append("--config.inpaint.backend=magic")
  elif case == "unwritable_workdir":
    (tmp_path / "file").write_text("x")
    workdir = tmp_path / "file" / "out"
  elif case == "unknown_preset":
    args.append("--config.schedule.preset=sideways")
  elif case == "zero_depth":
    np.save(depth, np.zeros((48, 64), np.float32))
  elif case == "dataset_missing_gt":
    data = tmp_path / "ds"
    for sub, name in (("input", "5_4.jpg"), ("gt/10", "5_5.jpg")):
      os.makedirs(data / sub)
      Image.fromarray(np.zeros((68, 120, 3), np.uint8)).save(data / sub / name)
    args = [f"--config.input.dataset={data}", "--config.input.scene=5",
            "--config.depth.input_backend=constant", "--config.schedule.angles=(10,-10)"]
  elif case == "truncated_jpeg":
    Image.open(img).save(tmp_path / "img.jpg")
    data = (tmp_path / "img.jpg").read_bytes()
    (tmp_path / "img.jpg").write_bytes(data[:len(data) // 2])
    args[0] = f"--config.input.image={tmp_path / 'img.jpg'}"
  elif case == "depth_millimetres":
    np.save(depth, np.full((48, 64), 2000, np.uint16))
  elif case == "tiny_image":
    _image(tmp_path, "dot.png", size=(1, 1))
    args = [f"--config.input.image={tmp_path / 'dot.png'}"]
  elif case == "squashed_aspect":
    _image(tmp_path, "pano.png", size=(2000, 40))
    args = [f"--config.input.image={tmp_path / 'pano.png'}"]
  elif case == "foreign_workdir":
    workdir.mkdir()
    (workdir / "notes.txt").write_text("mine")
  proc = run_program(workdir, *args)
  assert proc.returncode == 2, (proc.stdout[-500:], proc.stderr[-1500:])
  lines = [l for l in proc.stderr.strip().splitlines() if l.startswith("error:")]
  assert len(lines) == 1, proc.stderr
  assert "Traceback" not in proc.stderr
  want = {"truncated_jpeg": "truncated or corrupt JPEG", "depth_millimetres": "millimetres",
          "tiny_image": "at least 32 px", "squashed_aspect": "stretch",
          "foreign_workdir": "holds no fd_jax run"}.get(case, "")
  assert want in lines[0], lines[0]
  if case == "foreign_workdir":
    assert sorted(os.listdir(workdir)) == ["notes.txt"]
  elif case != "unwritable_workdir":
    assert not workdir.exists()
  assert not [p for p in os.listdir(tmp_path) if "partial" in p]
