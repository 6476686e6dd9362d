"""experiments/complete_scene.py (the absl program) end to end, and its bad-input errors.

One smoke run of the program (a module fixture, started from a folder outside the
repository so the relative `--config` is resolved against the program) serves every test
that reads a run's outputs. The bad-input cases run the program's own steps in-process
(the same `cli.check_workdir` and `pipeline.run`, so the same UserError and message); two
of them also run as subprocesses for what only a process shows: exit status 2 and one
`error:` line on stderr without a traceback.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

import strict_json
from configs import default
from fd_jax import cli
from fd_jax.completion import pipeline
from fd_jax.data import workdir as workdir_lib
from fd_jax.errors import UserError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PROGRAM = os.path.join(ROOT, "experiments", "complete_scene.py")


def run_program(workdir, *overrides, variant="smoke", cwd=ROOT):
  config = f"configs/default.py:{variant}"  # relative: found from any working directory
  cmd = [sys.executable, PROGRAM, f"--config={config}", f"--workdir={workdir}", *overrides]
  return subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, timeout=900)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
  """The `:smoke` run (poses +10, -10), started from a folder outside the repository."""
  outside = tmp_path_factory.mktemp("elsewhere")
  workdir = outside / "run"
  proc = run_program(workdir, cwd=str(outside))
  assert proc.returncode == 0, proc.stderr[-3000:]
  return workdir


@pytest.mark.slow
def test_smoke_run_writes_every_output(smoke_run):
  workdir = smoke_run
  for name in ("config.json", "caption.txt", "scene.ply", "metrics.json",
               "log.txt", "contact_sheet.png", "turntable.mp4", "views/+00.png",
               "views/+10.png", "views/-10.png",
               "steps/01_+10_mask.png", "steps/01_+10_inpainted.png",
               "steps/02_-10_inpainted.png", "transforms.json"):
    assert (workdir / name).is_file(), name
  # The defaults keep no per-step scene files, no scene.npz beside the PLY and no step
  # renders (output.step_scenes=counts, output.step_images=inpainted).
  for name in ("scene.npz", "scenes", "steps/01_+10_render.png"):
    assert not (workdir / name).exists(), name
  assert not (workdir / "path.mp4").exists()  # path_video=auto: the yaw sweep is the turntable
  metrics = json.loads((workdir / "metrics.json").read_text())
  entry = metrics["angles"]["10"]
  assert entry["coverage_after"] == pytest.approx(1.0)
  assert entry["coverage_before"] < 0.95
  assert np.isfinite(entry["psnr"]) and entry["psnr"] > 12
  assert set(metrics["timing_s"]) >= {"predict", "render", "inpaint", "optimise", "total"}
  from fd_jax.splatting import native  # pylint: disable=g-import-not-at-top
  assert metrics["rasterizer"] == native.describe()  # the path the run used, e.g. native
  assert f"rasterizer: {native.summary()}" in (workdir / "log.txt").read_text()
  assert sorted(os.listdir(workdir.parent)) == ["run"]  # no staging or partial folder left


@pytest.mark.slow
def test_smoke_run_writes_strict_json_and_h264(smoke_run):
  docs = strict_json.all_json(str(smoke_run))
  assert {"config.json", "metrics.json", workdir_lib.RUN_MARKER} <= set(docs)
  assert all(abs(x) < 1e300 for d in docs.values() for x in strict_json.numbers(d))
  # Pose 0 has no hole: its psnr_hole is null, not NaN.
  assert docs["metrics.json"]["angles"]["0"]["psnr_hole"] is None
  assert docs["metrics.json"]["angles"]["10"]["psnr_hole"] is not None
  imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
  reader = imageio_ffmpeg.read_frames(str(smoke_run / "turntable.mp4"))
  assert next(reader)["codec"].startswith("h264")
  reader.close()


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


# Each case: what goes wrong, and the part of its one-line message that names the problem
# (and the fix, where the message gives one). {tmp} is the test's folder.
BAD_INPUT = {
    "missing_image": "input image not found: '{tmp}/nope.png'; pass --config.input.image=FILE",
    "not_an_image": "cannot read image {tmp}/x.png: not a PNG or JPEG image",
    "depth_wrong_shape": "depth {tmp}/d.npy has shape (10, 10) but the image is (48, 64)",
    "depth_nan": "depth {tmp}/d.npy has 1 NaN, infinite, zero or negative values; depth must "
                 "be positive metres everywhere",
    "bad_intrinsics": "intrinsics fx=50.0 fy=50.0 cx=500.0 cy=24.0 do not fit the 64x48 image "
                      "(need fx, fy > 0 and the principal point inside)",
    "angle_out_of_range": "yaw angle 95 is outside (-90, 90) degrees",
    "empty_schedule": "schedule.angles is empty; give at least one yaw angle",
    "unknown_backend": "unknown inpaint backend 'magic'; choose one of ['opencv_ns', "
                       "'opencv_telea'",
    "unwritable_workdir": "cannot create the workdir's parent {tmp}/file",
    "unknown_preset": "unknown schedule.preset 'sideways'; choose one of ascending, outward10",
    "zero_depth": "depth {tmp}/d.npy has 3072 NaN, infinite, zero or negative values",
    "dataset_missing_gt": "ground-truth view missing: {tmp}/ds/gt/-10/5_3.jpg",
    "truncated_jpeg": "image {tmp}/img.jpg is truncated or corrupt JPEG data; re-export or "
                      "re-download it",
    "depth_millimetres": "has a median of 2000 m, implausible for a room (above 100 m): looks "
                         "like millimetres; convert it to metres",
    "tiny_image": "input image {tmp}/dot.png is 1x1; images must be at least 32 px a side",
    "squashed_aspect": "would stretch it 28.12x, over the 1.5x limit: set input.width/height to "
                       "the image's aspect, or input.allow_aspect_change=True",
    "foreign_workdir": "workdir {tmp}/out is not empty and holds no fd_jax run (no "
                       ".fd_jax_run.json); choose a new or empty folder, or pass --overwrite",
    "unknown_move": "schedule.path entry 2 'sideways:1:2': unknown move 'sideways'; use one "
                    "of forward, backward",
    "move_without_steps": "schedule.path entry 1 'forward:0.5': missing a number of steps; "
                          "write 'forward:AMOUNT:STEPS' (amount in metres)",
    "non_rigid_trajectory": "{tmp}/t.json frame 1: transform_matrix is not rigid",
    "non_finite_trajectory": "{tmp}/t.json frame 0: transform_matrix has NaN or infinite entries; give finite numbers",
}


def _bad_case(tmp_path, case):
  """(config overrides as --config flags, workdir) of `case`, its files written."""
  img = _image(tmp_path)
  depth = tmp_path / "d.npy"
  np.save(depth, np.full((48, 64), 2.0, np.float32))
  args = {"input.image": str(img), "input.depth": str(depth)}
  workdir = tmp_path / "out"
  if case == "missing_image":
    args["input.image"] = str(tmp_path / "nope.png")
  elif case == "not_an_image":
    (tmp_path / "x.png").write_text("hello")
    args["input.image"] = str(tmp_path / "x.png")
  elif case == "depth_wrong_shape":
    np.save(depth, np.ones((10, 10), np.float32))
  elif case == "depth_nan":
    bad = np.full((48, 64), 2.0, np.float32)
    bad[3, 4] = np.nan
    np.save(depth, bad)
  elif case == "bad_intrinsics":
    args.update({"input.cx": 500.0, "input.fx": 50.0})
  elif case == "angle_out_of_range":
    args["schedule.angles"] = (10.0, 95.0)
  elif case == "empty_schedule":
    args["schedule.angles"] = ()
  elif case == "unknown_backend":
    args["inpaint.backend"] = "magic"
  elif case == "unwritable_workdir":
    (tmp_path / "file").write_text("x")
    workdir = tmp_path / "file" / "out"
  elif case == "unknown_preset":
    args["schedule.preset"] = "sideways"
  elif case == "zero_depth":
    np.save(depth, np.zeros((48, 64), np.float32))
  elif case == "dataset_missing_gt":
    data = tmp_path / "ds"
    for sub, name in (("input", "5_4.jpg"), ("gt/10", "5_5.jpg")):
      os.makedirs(data / sub)
      Image.fromarray(np.zeros((68, 120, 3), np.uint8)).save(data / sub / name)
    args = {"input.dataset": str(data), "input.scene": "5", "depth.input_backend": "constant",
            "schedule.angles": (10.0, -10.0)}
  elif case == "truncated_jpeg":
    Image.open(img).save(tmp_path / "img.jpg")
    data = (tmp_path / "img.jpg").read_bytes()
    (tmp_path / "img.jpg").write_bytes(data[:len(data) // 2])
    args["input.image"] = str(tmp_path / "img.jpg")
  elif case == "depth_millimetres":
    np.save(depth, np.full((48, 64), 2000, np.uint16))
  elif case == "tiny_image":
    _image(tmp_path, "dot.png", size=(1, 1))
    args = {"input.image": str(tmp_path / "dot.png")}
  elif case == "squashed_aspect":
    _image(tmp_path, "pano.png", size=(2000, 40))
    args = {"input.image": str(tmp_path / "pano.png")}
  elif case == "foreign_workdir":
    workdir.mkdir()
    (workdir / "notes.txt").write_text("mine")
  elif case == "unknown_move":
    args["schedule.path"] = "backward:0.2:1,sideways:1:2"
  elif case == "move_without_steps":
    args["schedule.path"] = "forward:0.5"
  elif case in ("non_rigid_trajectory", "non_finite_trajectory"):
    bad = np.eye(4)
    if case == "non_rigid_trajectory":
      bad[0, 0] = 2.0  # a scale, not a rotation
    frames = [np.eye(4), bad] if case == "non_rigid_trajectory" else [np.full((4, 4), np.nan)]
    (tmp_path / "t.json").write_text(json.dumps({  # NaN as Python's json writes it
        "fl_x": 50, "fl_y": 50, "cx": 32, "cy": 24, "w": 64, "h": 48,
        "frames": [{"transform_matrix": f.tolist()} for f in frames]}))
    args["schedule.trajectory"] = str(tmp_path / "t.json")
  return args, workdir


def _nothing_written(tmp_path, case, workdir):
  if case == "foreign_workdir":
    assert sorted(os.listdir(workdir)) == ["notes.txt"]
  elif case != "unwritable_workdir":
    assert not workdir.exists()
  assert not [p for p in os.listdir(tmp_path) if "partial" in p]


@pytest.mark.parametrize("case", sorted(BAD_INPUT))
def test_bad_input_is_a_user_error_naming_the_problem_and_writes_nothing(tmp_path, case):
  """What the program does (`cli.check_workdir`, then `pipeline.run`), in-process."""
  args, workdir = _bad_case(tmp_path, case)
  config = default.get_config("smoke")
  config.update_from_flattened_dict(args)
  with pytest.raises(UserError) as info:
    cli.check_workdir(str(workdir))
    pipeline.run(config, str(workdir))
  message = " ".join(str(info.value).split())  # what cli.fail prints after "error: "
  assert BAD_INPUT[case].format(tmp=tmp_path) in message
  _nothing_written(tmp_path, case, workdir)


@pytest.mark.parametrize("case", ["depth_nan", "foreign_workdir"])
def test_bad_input_through_the_program_is_one_line_exit_2(tmp_path, case):
  args, workdir = _bad_case(tmp_path, case)
  flags = [f"--config.{k}={v}" for k, v in args.items()]
  proc = run_program(workdir, *flags)
  assert proc.returncode == 2, (proc.stdout[-500:], proc.stderr[-1500:])
  assert "Traceback" not in proc.stderr
  lines = [l for l in proc.stderr.strip().splitlines() if l.startswith("error:")]
  assert len(lines) == 1, proc.stderr
  assert lines[0] == "error: " + " ".join(lines[0][len("error: "):].split())
  assert BAD_INPUT[case].format(tmp=tmp_path) in lines[0], lines[0]
  _nothing_written(tmp_path, case, workdir)
