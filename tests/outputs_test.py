"""What a run writes (fd_jax/completion/outputs.py, callbacks.OutputWriter): the per-step
scenes of each `output.step_scenes`, the viewer's steps from counts against the full
scenes, the contact sheet's width, the background writer's files and its failures.

Tiny in-process runs (`tiny_runs.one_pose_config`: 64x36, one pose), compiled once."""

import json
import os

import numpy as np
import pytest
from PIL import Image

from fd_jax.completion import outputs, pipeline
from fd_jax.completion import schedule as schedule_lib
from fd_jax.data import writers
from fd_jax.errors import UserError
from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import ply
from fd_jax.viewer import run as run_lib
from fd_jax.viewer import scene as scene_lib
from fd_jax.viewer import splats

from tiny_runs import one_pose_config


def _run(tmp_path_factory, name, **output):
  c = one_pose_config()
  for k, v in output.items():
    if k == "optimise":
      c.optimise.enabled = v
    else:
      c.output[k] = v
  w = str(tmp_path_factory.mktemp(name) / "run")
  return w, pipeline.complete(c, w)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
  """{step_scenes: (workdir, Completion)} of the tiny run, and without optimisation."""
  out = {m: _run(tmp_path_factory, m, step_scenes=m) for m in outputs.STEP_SCENES}
  for m in ("counts", "all"):
    out[f"{m}/no-fit"] = _run(tmp_path_factory, f"{m}-nofit", step_scenes=m, optimise=False)
  out["sync"] = _run(tmp_path_factory, "sync", background=False)
  return out


def _files(workdir):
  return sorted(os.path.relpath(os.path.join(d, f), workdir)
                for d, _, fs in os.walk(workdir) for f in fs)


def _frames(workdir):
  with open(os.path.join(workdir, "cameras.json"), encoding="utf-8") as f:
    return json.load(f)["frames"]


@pytest.mark.slow
def test_step_scenes_modes_write_what_they_say(runs):
  w, done = runs["counts"]
  files = _files(w)
  assert "scene.ply" in files and "scene.npz" not in files
  assert not any(f.startswith("scenes/") for f in files)
  assert "steps/01_+10_render.png" not in files and "steps/01_+10_inpainted.png" in files
  n_final = gs.num_valid(done.scene)
  counts = [f["scene_count"] for f in _frames(w)]
  assert [f["scene"] for f in _frames(w)] == ["scene.ply"] * 2
  assert counts == [gs.num_valid(done.initial_scene), n_final]
  assert counts[0] == 2 * 64 * 36 < counts[1]  # R0: two layers per pixel, then the merge
  assert ply.read_ply(os.path.join(w, "scene.ply")).capacity == n_final

  w, done = runs["all"]
  files = _files(w)
  assert {"scene.ply", "scene.npz", "scenes/00_input.npz", "scenes/01_+10.npz"} <= set(files)
  assert [f["scene"] for f in _frames(w)] == ["scenes/00_input.npz", "scenes/01_+10.npz"]
  assert all("scene_count" not in f for f in _frames(w))
  with np.load(os.path.join(w, "scenes", "00_input.npz")) as z:
    assert len(z["means"]) == gs.num_valid(done.initial_scene)

  w, _ = runs["final"]
  files = _files(w)
  assert "scene.npz" in files and not any(f.startswith("scenes/") for f in files)
  assert all("scene" not in f for f in _frames(w))
  assert run_lib.load_run(w).final_scene.endswith("scene.npz")

  w, _ = runs["none"]
  files = _files(w)
  assert "scene.npz" not in files and not any(f.startswith("scenes/") for f in files)
  assert all("scene" not in f for f in _frames(w))
  assert [c.key for c in scene_lib.scene_choices(run_lib.load_run(w))] == ["final"]


@pytest.mark.slow
def test_every_mode_writes_the_same_final_scene_and_images(runs):
  """The modes change which scene files exist, nothing else: the PLY, views and
  metrics are byte-identical, and so are those of a run without the writer thread."""
  base, _ = runs["counts"]
  for name in ("all", "final", "none", "sync"):
    w, _ = runs[name]
    for f in ("scene.ply", "views/+10.png", "contact_sheet.png", "steps/01_+10_inpainted.png",
              "input.png", "transforms.json"):
      with open(os.path.join(base, f), "rb") as a, open(os.path.join(w, f), "rb") as b:
        assert a.read() == b.read(), (name, f)
    m = [json.load(open(os.path.join(d, "metrics.json"), encoding="utf-8"))["angles"]
         for d in (base, w)]
    assert m[0] == m[1]
  assert set(_files(runs["sync"][0])) == set(_files(base))


@pytest.mark.slow
def test_the_npz_scenes_match_the_ply(runs):
  w, done = runs["all"]
  from_ply = ply.read_ply(os.path.join(w, "scene.ply"))
  from_npz = splats.load_npz(os.path.join(w, "scene.npz"))
  for k in splats.SCENE_KEYS:
    np.testing.assert_array_equal(np.asarray(getattr(from_ply, k)),
                                  np.asarray(getattr(from_npz, k)), err_msg=k)
  assert from_ply.sh_degree == from_npz.sh_degree == done.scene.sh_degree


def _viewer_splats(workdir):
  scenes = scene_lib.SceneSplats(run_lib.load_run(workdir))
  return {c.key: scenes(c.key) for c in scenes.choices}


@pytest.mark.slow
def test_viewer_from_counts_equals_viewer_from_full_scenes(runs):
  """Without optimisation (nothing changes a Gaussian after its merge) the viewer's
  every step, built from scene.ply and the counts, is bit for bit the one built from
  each step's own full scene; with it, every step has the same Gaussians (counts) and
  the final scene is the same, only later fits' changes to earlier Gaussians are not
  kept."""
  full, counts = (_viewer_splats(runs[f"{m}/no-fit"][0]) for m in ("all", "counts"))
  assert list(full) == list(counts) == ["final", "00_input", "01_+10"]
  for key in full:
    for a, b in zip(full[key], counts[key]):
      np.testing.assert_array_equal(a, b, err_msg=key)
  full, counts = (_viewer_splats(runs[m][0]) for m in ("all", "counts"))
  assert list(full) == list(counts)
  for key in full:
    assert len(full[key][0]) == len(counts[key][0]), key
  for a, b in zip(full["final"], counts["final"]):
    np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_viewer_names_a_count_beyond_the_scene_file(runs, tmp_path):
  w, _ = runs["counts"]
  data = json.load(open(os.path.join(w, "cameras.json"), encoding="utf-8"))
  data["frames"][1]["scene_count"] += 5
  for f in ("scene.ply", "config.json", "input.png"):
    os.link(os.path.join(w, f), tmp_path / f)
  os.makedirs(tmp_path / "steps")
  for f in os.listdir(os.path.join(w, "steps")):
    os.link(os.path.join(w, "steps", f), tmp_path / "steps" / f)
  (tmp_path / "cameras.json").write_text(json.dumps(data))
  scenes = scene_lib.SceneSplats(run_lib.load_run(str(tmp_path)))
  with pytest.raises(UserError, match="fewer than the .* do not match"):
    scenes("01_+10")
  data["frames"][1]["scene_count"] = -1
  (tmp_path / "cameras.json").write_text(json.dumps(data))
  with pytest.raises(UserError, match="scene_count must be a count"):
    run_lib.load_run(str(tmp_path))


@pytest.mark.slow
@pytest.mark.parametrize("background", [True, False])
def test_a_failed_write_leaves_no_workdir_and_keeps_the_previous_run(runs, tmp_path,
                                                                      monkeypatch, background):
  """A writer that raises (here: the step's inpainted PNG) stops the run with its own
  error; the workdir keeps the previous run's files, no staging folder is left, and no
  half-written file exists anywhere."""
  previous, _ = runs["none"]
  w = tmp_path / "run"
  import shutil  # pylint: disable=g-import-not-at-top
  shutil.copytree(previous, w)
  before = {f: open(os.path.join(w, f), "rb").read() for f in _files(str(w))}
  real = writers.save_png
  boom = OSError(28, "No space left on device")

  def failing(path, image, **kw):
    if path.endswith("_inpainted.png"):
      raise boom
    real(path, image, **kw)

  monkeypatch.setattr(writers, "save_png", failing)
  c = one_pose_config()
  c.output.background = background
  with pytest.raises(OSError) as info:
    pipeline.complete(c, str(w))
  assert info.value is boom
  assert sorted(os.listdir(tmp_path)) == ["run"]  # no .run.partial-* left, no lock
  assert {f: open(os.path.join(w, f), "rb").read() for f in _files(str(w))} == before


def test_contact_sheet_is_shrunk_to_its_width():
  poses = [schedule_lib.Pose.yaw(a) for a in (10.0, -10.0)]
  order = schedule_lib.evaluation_poses(poses)
  rng = np.random.default_rng(0)
  renders = {p: rng.random((68, 120, 3)).astype(np.float32) for p in order}
  full = outputs.contact_sheet(poses, renders, {})
  assert full.shape == (18 + 68, 3 * 120, 3)
  assert np.array_equal(full, outputs.contact_sheet(poses, renders, {}, max_width=0))
  assert np.array_equal(full, outputs.contact_sheet(poses, renders, {}, max_width=400))
  small = outputs.contact_sheet(poses, renders, {order[0]: renders[order[0]]},
                                max_width=180)
  assert small.shape == (2 * (18 + 34), 3 * 60, 3)  # 60 px columns, the aspect kept
  # Area-averaged: each 2x2 block of the 8-bit render, to within one 8-bit step (PIL's
  # fixed-point box filter).
  u8 = writers.to_uint8(renders[order[0]]).astype(np.float64)
  blocks = u8.reshape(34, 2, 60, 2, 3).mean((1, 3)) / 255.0
  np.testing.assert_allclose(small[18:52, :60], blocks, atol=1.01 / 255)
  np.testing.assert_array_equal(small[-34:, 60:], 0.0)  # no ground truth for that pose


@pytest.mark.parametrize("field,value,match", [
    ("step_scenes", "deltas", "step_scenes 'deltas' is unknown"),
    ("step_images", "render", "step_images 'render' is unknown"),
    ("contact_sheet_width", -1, "contact_sheet_width must be"),
    ("png_compress_level", 10, "png_compress_level must be a zlib level 0..9, got 10"),
    ("png_compress_level", True, "png_compress_level must be a zlib level 0..9, got True"),
])
def test_bad_output_settings_are_user_errors(field, value, match):
  c = one_pose_config()
  with c.unlocked():
    c.output[field] = value
  with pytest.raises(UserError, match=match):
    pipeline.validate_config(c, None)


def test_png_levels_keep_the_pixels_and_trade_size(tmp_path):
  y, x = np.mgrid[0:120, 0:160] / 160.0  # a photograph-like smooth image with texture
  rng = np.random.default_rng(0)
  image = np.stack([x, y, 0.5 * (x + y)], -1) + rng.uniform(0, 0.03, (120, 160, 3))
  image = np.clip(image, 0, 1).astype(np.float32)
  sizes = {}
  for level in (0, 1, 9):
    path = str(tmp_path / f"{level}.png")
    outputs._png(_config_with(png_compress_level=level))(path, image)  # pylint: disable=protected-access
    np.testing.assert_array_equal(np.asarray(Image.open(path)), writers.to_uint8(image))
    sizes[level] = os.path.getsize(path)
  assert sizes[0] > sizes[1] > sizes[9]


def _config_with(**output):
  c = one_pose_config()
  with c.unlocked():
    for k, v in output.items():
      c.output[k] = v
  return c
