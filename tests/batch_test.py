"""fd_jax.completion.batch and experiments/complete_folder.py with the local executor
(the Ray executor runs it on a cluster in tests/executor_test.py)."""

import json
import os
import subprocess
import sys

import pytest
from PIL import Image

from configs import complete_folder as batch_config
from fd_jax.completion import batch, pipeline
from fd_jax.data import workdir as workdir_lib
from fd_jax.errors import UserError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PROGRAM = os.path.join(ROOT, "experiments", "complete_folder.py")
# The smallest run: 64x36, one pose, no optimisation, no videos.
TINY = {"pipeline.input.width": 64, "pipeline.input.height": 36,
        "pipeline.schedule.angles": (10.0,), "pipeline.optimise.enabled": False,
        "pipeline.output.turntable": False, "pipeline.output.path_video": "off"}


def tiny_config(**overrides):
  config = batch_config.get_config("smoke")
  config.update_from_flattened_dict({**TINY, **overrides})
  config.lock()
  return config


def write_photos(folder, names, size=(96, 54)):
  """Real photographs (scikit-image's) resized to `size`, one per name."""
  from skimage import data  # pylint: disable=g-import-not-at-top
  os.makedirs(folder, exist_ok=True)
  sources = ("astronaut", "coffee", "chelsea", "rocket")
  for i, name in enumerate(names):
    image = Image.fromarray(getattr(data, sources[i % len(sources)])()).resize(size)
    image.save(os.path.join(folder, name))
  return folder


def test_photographs_are_the_image_files_in_name_order(tmp_path):
  write_photos(tmp_path, ["b.JPG", "a.png", "c.jpeg"])
  (tmp_path / "notes.txt").write_text("not a photograph")
  (tmp_path / "sub.png").mkdir()  # a folder named like one is not a photograph
  got = batch.photographs(str(tmp_path))
  assert [os.path.basename(p) for p in got] == ["a.png", "b.JPG", "c.jpeg"]


@pytest.mark.parametrize("damage,message", [
    ("missing", "--input_dir {d}/nothing is not a folder"),
    ("empty", "--input_dir {d}/in holds no photographs (jpg, jpeg, png"),
    ("unreadable", "{d}/in/b.jpg is not a readable image"),
    ("same_stem", "a.jpg and a.png in {d}/in would share the workdir a; rename one"),
])
def test_bad_input_folders_are_user_errors_before_any_work(tmp_path, damage, message):
  folder = tmp_path / "in"
  if damage != "missing":
    folder.mkdir()
  if damage == "unreadable":
    write_photos(folder, ["a.jpg"])
    (folder / "b.jpg").write_bytes(b"not a jpeg")
  elif damage == "same_stem":
    write_photos(folder, ["a.jpg", "a.png"])
  given = tmp_path / "nothing" if damage == "missing" else folder
  out = tmp_path / "out"
  with pytest.raises(UserError) as info:
    batch.run(tiny_config(), str(given), str(out), log=lambda line: None)
  assert message.format(d=tmp_path) in str(info.value)
  assert not out.exists()


def test_bad_executor_is_a_user_error(tmp_path):
  write_photos(tmp_path / "in", ["a.jpg"])
  with pytest.raises(UserError, match="unknown batch.executor 'slurm'; use local or ray"):
    batch.run(tiny_config(**{"batch.executor": "slurm"}), str(tmp_path / "in"),
              str(tmp_path / "out"))
  with pytest.raises(UserError, match=r"batch.ray_max_retries=-1 must be >= 0"):
    batch.run(tiny_config(**{"batch.ray_max_retries": -1}), str(tmp_path / "in"),
              str(tmp_path / "out"))


@pytest.mark.slow
def test_folder_completes_each_photo_as_complete_scene_does_and_rerun_skips(tmp_path):
  photos = write_photos(tmp_path / "in", ["room.jpg", "cat.png"])
  out = tmp_path / "out"
  lines = []
  config = tiny_config()
  summary = batch.run(config, str(photos), str(out), log=lines.append)
  assert summary["photos"].keys() == {"cat.png", "room.jpg"}
  for stem in ("room", "cat"):
    assert (out / stem / workdir_lib.RUN_MARKER).is_file()
    assert (out / stem / "scene.ply").is_file()
    assert json.loads((out / stem / "config.json").read_text())["input"]["image"].endswith(
        f"{stem}.{'jpg' if stem == 'room' else 'png'}")
  assert json.loads((out / "batch.json").read_text()) == summary
  assert {v["status"] for v in summary["photos"].values()} == {"done"}
  assert "2 photograph(s)" in lines[0] and "2 to complete" in lines[0]
  # Each photograph's scene is what a single run of the pipeline on it makes.
  single = pipeline.run(_with_image(config.pipeline, str(photos / "room.jpg")),
                        str(tmp_path / "single"))
  # scene.ply holds the scene in full (float32; the default run writes no scene.npz).
  a, b = (out / "room" / "scene.ply").read_bytes(), (tmp_path / "single" / "scene.ply").read_bytes()
  assert a == b and single["num_gaussians"] > 0
  # A rerun skips both (their runs finished) and leaves them untouched.
  stamp = os.stat(out / "room" / workdir_lib.RUN_MARKER).st_mtime_ns
  again = batch.run(config, str(photos), str(out), log=lines.append)
  assert {v["status"] for v in again["photos"].values()} == {"skipped"}
  assert os.stat(out / "room" / workdir_lib.RUN_MARKER).st_mtime_ns == stamp
  assert "0 to complete, 2 finished before" in lines[-1]


def _with_image(pipeline_config, image):
  cfg = pipeline_config.copy_and_resolve_references()
  with cfg.unlocked():
    cfg.input.image = image
  return cfg


def test_program_reports_bad_input_in_one_line(tmp_path):
  (tmp_path / "in").mkdir()
  proc = subprocess.run([sys.executable, PROGRAM, f"--input_dir={tmp_path / 'in'}",
                         f"--output_dir={tmp_path / 'out'}"], capture_output=True, text=True,
                        cwd=ROOT, timeout=300, check=False)
  assert proc.returncode == 2
  lines = proc.stderr.strip().splitlines()
  assert len(lines) == 1 and lines[0].startswith("error: --input_dir "), proc.stderr
  assert "holds no photographs" in lines[0]
