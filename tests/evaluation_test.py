"""The evaluation protocol's pieces: methods, overrides, shards, dataset checks, records."""

import json
import os

import numpy as np
import pytest
from PIL import Image

from scipy import ndimage

from configs import default, eval_replica20, eval_synthetic
from fd_jax import backends
from fd_jax.completion import reproject, stages
from fd_jax.data import inputs, replica
from fd_jax.errors import UserError
from fd_jax.evaluation import consistency, metrics, view_consistency
from fd_jax.evaluation import runner as evaluation
from fd_jax.splatting import camera


def _eval_config(variant=None):
  return eval_synthetic.get_config(variant)


def test_method_kinds_and_overrides():
  m = evaluation.method_from_config("x", eval_replica20.method(
      "pipeline", depth=dict(align=False), schedule=dict(preset="outward5", angles=(10, -10)),
      caption=dict(prompt="a big room")))
  assert m.kind == "pipeline"
  assert sorted(m.overrides) == [("caption.prompt", "a big room"), ("depth.align", False),
                                 ("schedule.angles", (10, -10)), ("schedule.preset", "outward5")]
  assert evaluation.method_from_config(
      "b", eval_replica20.method("r0_only")) == evaluation.Method("b", "r0_only")
  with pytest.raises(UserError, match="unknown kind 'nerf'"):
    evaluation.method_from_config("n", eval_replica20.method("nerf"))
  with pytest.raises(UserError, match="config dict with a 'kind'"):
    evaluation.method_from_config("n", "pipeline: depth.align")
  with pytest.raises(UserError, match="unknown entries"):
    evaluation.method_from_config("n", {"kind": "pipeline", "depth": {"align": False}})


def test_flash3d_only_is_a_deprecated_alias_of_r0_only():
  """The old kind and the old method name still work, each with a one-line warning that
  names the new name."""
  with pytest.warns(FutureWarning, match="'flash3d_only' is deprecated; use 'r0_only'") as w:
    m = evaluation.method_from_config("old", eval_replica20.method("flash3d_only"))
  assert m == evaluation.Method("old", "r0_only")
  assert len(w) == 1 and "\n" not in str(w[0].message)
  c = _eval_config()
  with c.unlocked():
    c.methods = "flashdreamer,flash3d_only"
  with pytest.warns(FutureWarning, match="method 'flash3d_only' is deprecated; use 'r0_only'"):
    methods = evaluation.methods_from_config(c)
  assert [(m.name, m.kind) for m in methods] == [("flashdreamer", "pipeline"),
                                                 ("r0_only", "r0_only")]
  with c.unlocked():
    c.methods = "r0_only,flash3d_only"
  with pytest.warns(FutureWarning), pytest.raises(UserError, match="lists r0_only twice"):
    evaluation.methods_from_config(c)
  assert "flash3d_only" not in c.variants and "r0_only" in c.variants


def test_r0_only_label_names_the_predictor():
  c = _eval_config()
  m = evaluation.method_from_config("r0_only", c.variants["r0_only"])
  assert evaluation.method_label(m, c.pipeline) == "R0 only (geometric)"
  flash = evaluation.apply_overrides(c.pipeline, [("predictor.backend", "flash3d")])
  assert evaluation.method_label(m, flash) == "R0 only (flash3d)"
  p = evaluation.Method("flashdreamer", "pipeline")
  assert evaluation.method_label(p, c.pipeline) == "flashdreamer"


def test_variants_combine_left_to_right():
  c = eval_replica20.get_config("paper,smoke")
  assert (c.pipeline.input.width, c.pipeline.input.pad, c.data.num_scenes) == (128, 32, 3)
  assert c.pipeline.optimise.iters == 5 and c.pipeline.render.eps2d == 0.3
  c = default.get_config("smoke,paper")
  assert c.input.width == 576 and c.optimise.iters == 100
  with pytest.raises(ValueError, match="unknown config variant 'fast'"):
    default.get_config("smoke,fast")


def test_every_configured_variant_applies_to_the_pipeline_config():
  c = _eval_config()
  with c.unlocked():
    c.methods = ",".join(c.variants)
  methods = evaluation.methods_from_config(c)
  assert [m.name for m in methods] == list(c.variants)
  step5 = next(m for m in methods if m.name == "step5")
  cfg = evaluation.apply_overrides(c.pipeline, step5.overrides)
  assert cfg.schedule.preset == "outward5" and c.pipeline.schedule.preset == ""  # a copy
  cfg = evaluation.apply_overrides(c.pipeline, [("optimise.lr_means", 1)])  # int -> float
  assert cfg.optimise.lr_means == 1.0 and isinstance(cfg.optimise.lr_means, float)


@pytest.mark.parametrize("methods,match", [
    ("", "empty"), ("flashdreamer,flashdreamer", "twice"), ("mine", "unknown method 'mine'")])
def test_bad_method_lists(methods, match):
  c = _eval_config()
  with c.unlocked():
    c.methods = methods
  with pytest.raises(UserError, match=match):
    evaluation.methods_from_config(c)


def test_a_method_cannot_take_the_tables_consistency_key():
  c = _eval_config()
  with c.unlocked():
    c.variants.consistency = eval_replica20.method("r0_only")
    c.methods = "r0_only,consistency"
  with pytest.raises(UserError, match="a method cannot be named 'consistency'"):
    evaluation.methods_from_config(c)


def test_warp_depth_2d_is_a_configured_method_of_both_configs():
  for c in (eval_replica20.get_config(), _eval_config()):
    m = evaluation.method_from_config("warp_depth_2d", c.variants.warp_depth_2d)
    # Its own z-buffer tolerance (configs/eval_replica20.WARP_DEPTH_REL_TOL), not the
    # pipeline's re-projection check.
    assert m == evaluation.Method("warp_depth_2d", "warp_depth_2d",
                                  (("reproject.rel_tol", eval_replica20.WARP_DEPTH_REL_TOL),))
    assert eval_replica20.WARP_DEPTH_REL_TOL == 0.12
    assert evaluation.apply_overrides(c.pipeline, m.overrides).reproject.rel_tol == 0.12
    assert c.pipeline.reproject.rel_tol == 0.02
    assert "warp_depth_2d" not in c.methods.split(",")  # not in the default lists
    assert c.consistency.enabled and c.consistency.border_px == 15


def test_bad_overrides_name_the_key():
  c = _eval_config()
  with pytest.raises(UserError, match="no config section 'nope'"):
    evaluation.apply_overrides(c.pipeline, [("nope.x", 1)])
  with pytest.raises(UserError, match="depth.nope: no such config field"):
    evaluation.apply_overrides(c.pipeline, [("depth.nope", 1)])
  with pytest.raises(UserError, match="depth.align="):
    evaluation.apply_overrides(c.pipeline, [("depth.align", "yes")])


def test_shards_are_disjoint_and_cover_the_scenes():
  scenes = [str(i) for i in range(11)]
  parts = [evaluation.shard(scenes, i, 4) for i in range(4)]
  assert sorted(sum(parts, []), key=int) == scenes
  assert all(not set(a) & set(b) for i, a in enumerate(parts) for b in parts[i + 1:])
  assert evaluation.shard(scenes, 0, 1) == scenes
  for bad in [(4, 4), (-1, 2), (0, 0)]:
    with pytest.raises(UserError, match="shard_index"):
      evaluation.shard(scenes, *bad)


def test_angle_keys():
  assert [evaluation.angle_key(a) for a in (-30, -5.0, 10, 30.0)] == ["-30", "-05", "+10", "+30"]


def _layout(root, scenes=("1", "2"), size=(40, 24), angles=replica.ANGLES):
  rng = np.random.default_rng(0)
  for s in scenes:
    paths = replica.paths(str(root), s)
    for p in [paths["input"]] + [paths["gt"][a] for a in angles]:
      os.makedirs(os.path.dirname(p), exist_ok=True)
      Image.fromarray(rng.integers(0, 255, (size[1], size[0], 3), np.uint8)).save(p)
  captions = {f"{s}_4.jpg": f"room {s}" for s in scenes}
  (root / "input" / "image_prompt_mapping.json").write_text(json.dumps(captions))


class _Data:
  scenes = ""
  num_scenes = 0


def test_select_scenes(tmp_path):
  _layout(tmp_path, scenes=("3", "10", "2"))
  d = _Data()
  assert evaluation.select_scenes(str(tmp_path), d) == ["2", "3", "10"]
  d.scenes = "10, 3"
  assert evaluation.select_scenes(str(tmp_path), d) == ["10", "3"]
  d.num_scenes = 1
  assert evaluation.select_scenes(str(tmp_path), d) == ["10"]
  d.scenes = "4"
  with pytest.raises(UserError, match="scene\\(s\\) 4 not in"):
    evaluation.select_scenes(str(tmp_path), d)


def test_select_scenes_of_the_synthetic_suite_keeps_its_seeds(tmp_path):
  """A suite folder written by a larger run: `synthetic_count` still picks the rooms."""
  _layout(tmp_path, scenes=("100", "101", "102", "103", "7"))
  d = _Data()
  d.synthetic, d.synthetic_first_seed, d.synthetic_count = True, 101, 2
  assert evaluation.select_scenes(str(tmp_path), d) == ["101", "102"]
  d.synthetic = False
  assert evaluation.select_scenes(str(tmp_path), d) == ["7", "100", "101", "102", "103"]


def test_shards_write_only_their_own_rooms_of_the_synthetic_suite(tmp_path):
  """Two shards of one evaluation write the suite in parallel: each renders its rooms
  only, both list every seed (their scenes.json and shard split agree) and the caption
  mapping names every room whichever shard wrote it last."""
  c = eval_synthetic.get_config()
  c.data.synthetic_first_seed, c.data.synthetic_count = 5, 3
  c.data.synthetic_width, c.data.synthetic_height, c.data.synthetic_supersample = 32, 18, 1
  root = evaluation.dataset_root(c, str(tmp_path), index=1, num=2)
  assert root == str(tmp_path / "suite")
  assert replica.scenes(root) == ["6"]  # shard 1 of 2 of seeds 5, 6, 7
  assert evaluation.select_scenes(root, c.data) == ["5", "6", "7"]
  assert evaluation.shard(evaluation.select_scenes(root, c.data), 1, 2) == ["6"]
  evaluation.dataset_root(c, str(tmp_path), index=0, num=2)
  assert replica.scenes(root) == ["5", "6", "7"]
  captions = json.loads(open(replica.paths(root, "")["captions"], encoding="utf-8").read())
  assert sorted(captions) == ["5_4.jpg", "6_4.jpg", "7_4.jpg"]
  c.data.scenes, c.data.root = "7", str(tmp_path / "other")  # data.scenes picks the rooms
  evaluation.dataset_root(c, str(tmp_path), index=0, num=1)
  assert replica.scenes(str(tmp_path / "other")) == ["7"]
  c.data.scenes = "8"
  with pytest.raises(UserError, match="scene\\(s\\) 8 not in"):
    evaluation.select_scenes(str(tmp_path / "other"), c.data)


def test_select_scenes_of_an_empty_or_missing_folder(tmp_path):
  with pytest.raises(UserError, match="is not a folder"):
    evaluation.select_scenes(str(tmp_path / "nope"), _Data())
  (tmp_path / "input").mkdir()
  with pytest.raises(UserError, match="empty or not in the Replica-20 layout"):
    evaluation.select_scenes(str(tmp_path), _Data())


def test_check_dataset_accepts_a_complete_layout(tmp_path):
  _layout(tmp_path)
  assert evaluation.check_dataset(str(tmp_path), ["1", "2"], replica.ANGLES,
                                  captions=True) == (40, 24)


def test_check_dataset_names_a_missing_ground_truth_file(tmp_path):
  _layout(tmp_path)
  missing = replica.paths(str(tmp_path), "2")["gt"][20.0]
  os.remove(missing)
  with pytest.raises(UserError, match=f"missing file {missing} \\(scene 2\\)"):
    evaluation.check_dataset(str(tmp_path), ["1", "2"], replica.ANGLES, captions=False)
  # Angles that are not evaluated need no file.
  evaluation.check_dataset(str(tmp_path), ["1", "2"], [-30.0, 10.0], captions=False)


def test_check_dataset_names_a_size_mismatch_and_an_unreadable_image(tmp_path):
  _layout(tmp_path)
  bad = replica.paths(str(tmp_path), "2")["gt"][-10.0]
  Image.new("RGB", (41, 24)).save(bad, format="JPEG")
  with pytest.raises(UserError, match=f"{bad} is 41x24 but .* is 40x24"):
    evaluation.check_dataset(str(tmp_path), ["1", "2"], replica.ANGLES, captions=False)
  with open(bad, "wb") as f:
    f.write(b"not an image")
  with pytest.raises(UserError, match=f"{bad} is not a readable image"):
    evaluation.check_dataset(str(tmp_path), ["1", "2"], replica.ANGLES, captions=False)


def test_check_dataset_captions(tmp_path):
  _layout(tmp_path)
  mapping = tmp_path / "input" / "image_prompt_mapping.json"
  mapping.write_text(json.dumps({"1_4.jpg": "a room"}))
  with pytest.raises(UserError, match="no caption for 2_4.jpg"):
    evaluation.check_dataset(str(tmp_path), ["1", "2"], replica.ANGLES, captions=True)
  mapping.write_text("{not json")
  with pytest.raises(UserError, match="not valid JSON"):
    evaluation.check_dataset(str(tmp_path), ["1", "2"], replica.ANGLES, captions=True)
  mapping.unlink()
  with pytest.raises(UserError, match="caption mapping file .* missing"):
    evaluation.check_dataset(str(tmp_path), ["1", "2"], replica.ANGLES, captions=True)


TINY_ANGLES = [-30.0, -20.0, 20.0]
SETTINGS = view_consistency.ConsistencySettings(erode_px=2, rel_tol=0.02, border_px=15,
                                                dis_preset="medium")


def _noise_inpainter(config):
  """A deliberately inconsistent 2D method's inpainter: uniform noise of its seed (one
  per view) in the hole."""
  del config
  def fill(image, mask, *, prompt="", seed=0):
    del prompt
    noise = np.random.default_rng(seed).uniform(size=np.shape(image)).astype(np.float32)
    return np.where(np.asarray(mask)[..., None], noise, image)
  return fill


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
  """r0_only, the three 2D baselines and a per-view noise fill (`noisy`, warp_homography
  with `_noise_inpainter`) on one small synthetic scene (the 120x68 ground truth and 64x36
  working size of tests/evaluate_test.py), with consistency."""
  tmp = tmp_path_factory.mktemp("tiny")
  data, w = tmp / "data", tmp / "w"
  replica.write_synthetic_suite(str(data), [5], width=120, height=68, supersample=1)
  c = _eval_config("smoke")
  with c.unlocked():
    c.pipeline.input.width, c.pipeline.input.height = 64, 36
  ev = evaluation.SceneEvaluator(str(data), str(w), TINY_ANGLES, consistency=SETTINGS,
                                 log=lambda m: None)
  recs = {}
  with pytest.MonkeyPatch.context() as mp:
    mp.setitem(backends.INPAINTERS, "noise", _noise_inpainter)
    for name in ("r0_only", "warp_inpaint_2d", "warp_homography", "warp_depth_2d", "noisy"):
      spec = (eval_replica20.method("warp_homography", inpaint=dict(backend="noise"))
              if name == "noisy" else eval_replica20.method(name))
      recs[name] = ev.run(c.pipeline, evaluation.method_from_config(name, spec), "5", seed=0)
  return {"data": data, "w": w, "recs": recs, "evaluator": ev, "config": c}


def _result(tiny, name, angle):
  path = evaluation.result_path(str(tiny["w"]), name, angle, "5")
  return np.asarray(Image.open(path), np.float32) / 255.0


def test_baselines_on_a_tiny_scene(tiny):
  # r0_only and warp_inpaint_2d end to end on one small synthetic scene: images at
  # the ground-truth size, the hole black for r0_only and filled by the 2-D baseline.
  data, w, recs = tiny["data"], str(tiny["w"]), tiny["recs"]
  for name in recs:
    for a in TINY_ANGLES:
      assert Image.open(evaluation.result_path(w, name, a, "5")).size == (120, 68)
  only, warp = _result(tiny, "r0_only", -30.0), _result(tiny, "warp_inpaint_2d", -30.0)
  hole_frac = recs["r0_only"]["angles"]["-30"]["hole_fraction"]
  assert 0.15 < hole_frac < 0.6  # the left part of a -30 degree view is unseen
  assert (only.max(-1) == 0).mean() > 0.5 * hole_frac  # left black
  assert (warp.max(-1) == 0).mean() < 0.01  # filled
  for name in recs:
    r = recs[name]["angles"]["-30"]
    assert np.isfinite(r["psnr"]) and -1 <= r["ssim"] <= 1 and r["clip"] is None
  assert (recs["warp_inpaint_2d"]["angles"]["-30"]["psnr_hole"]
          > recs["r0_only"]["angles"]["-30"]["psnr_hole"] + 3)
  # The exact warp of I0 at the ground truth's resolution is never below splatting a 64x36
  # copy: +0.03 / +0.43 dB at -30 / +20 with R0's colour fit (r0_fit; 0.4 dB at -30 before
  # it, 0.5+ with the old one-layer R0).
  for a in ("-30", "+20"):
    assert recs["warp_homography"]["angles"][a]["psnr"] > recs["warp_inpaint_2d"]["angles"][a][
        "psnr"] - 0.1
  assert recs["r0_only"]["label"] == "R0 only (geometric)"  # which predictor made R0
  assert recs["warp_inpaint_2d"]["label"] == "warp_inpaint_2d"
  assert recs["r0_only"]["caption"] == json.loads(
      (data / "input" / "image_prompt_mapping.json").read_text())["5_4.jpg"]
  # A record makes a re-run skip the work.
  mtime = os.path.getmtime(evaluation.record_path(w, "r0_only", "5"))
  tiny["evaluator"].run(tiny["config"].pipeline, evaluation.method_from_config(
      "r0_only", eval_replica20.method("r0_only")), "5", seed=0)
  assert os.path.getmtime(evaluation.record_path(w, "r0_only", "5")) == mtime


def test_methods_of_one_config_share_r0_and_its_renders(tiny):
  # r0_only, warp_inpaint_2d, warp_homography and warp_depth_2d run one config: one
  # prediction of R0, rendered once per view for their holes. `noisy` has its own config,
  # which differs in its inpainter only: its R0 is the same fitted scene (colour_fit's
  # memo returns the object it made), so its renders are served from memory too.
  (renderer,) = tiny["evaluator"]._renderers.values()  # pylint: disable=protected-access
  assert renderer.memo_hits == 4 * len(TINY_ANGLES)


def test_records_carry_consistency_of_consecutive_views_in_angle_order(tiny):
  for name, rec in tiny["recs"].items():
    c = rec["consistency"]
    assert c["pairs"] == ["-30/-20", "-20/+20"], name
    assert set(c["reprojection"]) == set(c["pairs"])
    assert set(c["flow_epe"]) == set(c["pairs"]) | {"mean"}
    assert c["flow_epe"]["mean"] == pytest.approx(np.mean([c["flow_epe"][p] for p in c["pairs"]]))
    # -20 and +20 share no ray that I0 did not see: nothing to count, None (never NaN).
    assert c["reprojection"]["-20/+20"] == {"psnr": None, "pixels": 0}, name
  for name in ("warp_inpaint_2d", "warp_homography", "warp_depth_2d", "noisy"):
    cell = tiny["recs"][name]["consistency"]["reprojection"]["-30/-20"]
    assert cell["pixels"] > 100 and np.isfinite(cell["psnr"]), name
  # R0 has no surface where it left the hole: nothing of its own to agree on.
  assert tiny["recs"]["r0_only"]["consistency"]["reprojection"]["-30/-20"]["pixels"] < 20


def test_per_view_noise_is_far_less_consistent_than_one_fill(tiny):
  recs = tiny["recs"]
  psnr = {m: recs[m]["consistency"]["reprojection"]["-30/-20"]["psnr"] for m in recs
          if m != "r0_only"}
  assert psnr["noisy"] < 12.0  # uniform noise against independent noise: ~7.8 dB
  for m in ("warp_inpaint_2d", "warp_homography", "warp_depth_2d"):
    assert psnr[m] > psnr["noisy"] + 10, psnr  # measured 44-47 dB against 9 dB
  epe = {m: recs[m]["consistency"]["flow_epe"]["-30/-20"] for m in psnr}
  assert epe["noisy"] > 1.5 * max(epe[m] for m in epe if m != "noisy"), epe


def test_the_consistency_pairs_recomputed_from_the_saved_images(tiny):
  """The homography pair of warp_homography, from its saved views and the rays I0 saw."""
  rec = tiny["recs"]["warp_homography"]["consistency"]["reprojection"]["-30/-20"]
  cam = inputs.dataset_camera(tiny["config"].pipeline.input, 120, 68)
  ca, cb = camera.rotate_yaw(cam, -30.0), camera.rotate_yaw(cam, -20.0)
  unseen = reproject.unseen_by([cam], cb)
  got = consistency.rotation_consistency(_result(tiny, "warp_homography", -30.0), ca,
                                         _result(tiny, "warp_homography", -20.0), cb,
                                         unseen, erode_px=2)
  # R0's hole (rendered alpha) and the exact unseen rays differ along the edge only.
  assert got.count == pytest.approx(rec["pixels"], rel=0.15)
  assert got.psnr == pytest.approx(rec["psnr"], abs=1.0)


def test_warp_depth_2d_matches_the_homography_warp_on_rotations(tiny):
  """On a pure rotation warp_depth_2d is the homography warp of I0 at its own resolution
  (120x68, the working 64x36 depth carried to it) where I0 saw the view (depth cancels):
  level with warp_homography against the truth, far above R0's splat of the working copy."""
  recs = tiny["recs"]
  cfg = evaluation.apply_overrides(tiny["config"].pipeline, [])
  native = np.asarray(Image.open(tiny["data"] / "input" / "5_4.jpg"), np.float32) / 255.0
  cam = inputs.dataset_camera(cfg.input, 120, 68)
  got = {}
  for a in TINY_ANGLES:
    k = evaluation.angle_key(a)
    target = camera.rotate_yaw(cam, a)
    reference, seen = reproject.warp_rotation(native, cam, target)
    seen = ndimage.binary_erosion(seen, iterations=3)  # past the dilated hole
    assert seen.mean() > 0.3
    got[k] = float(metrics.psnr(_result(tiny, "warp_depth_2d", a), reference, seen))
    splat = float(metrics.psnr(_result(tiny, "warp_inpaint_2d", a), reference, seen))
    # Measured 28.7-30.9 dB (a tent splat, i.e. bilinear, against a bicubic warp of the
    # same 120x68 image); R0's splat of the 64x36 copy 26.6-27.6 dB with its colour fit
    # (r0_fit; 25.2-26.1 dB without) and its second layer 1 % behind (27.3-28.2 at 5 %;
    # docs/results.md "The loop's fit" has the trade-off on the suite's rooms).
    assert got[k] > 27.5, (k, got)
    assert splat > 26.3, (k, splat)
    assert got[k] > splat + 0.5, k
    # Against the truth: 0.45 dB below to 0.11 dB above warp_homography (the working copy
    # warped instead: 0.03-0.44 dB below).
    assert (recs["warp_homography"]["angles"][k]["psnr"] - 0.6
            < recs["warp_depth_2d"]["angles"][k]["psnr"]
            < recs["warp_homography"]["angles"][k]["psnr"] + 0.6), k
  assert recs["warp_depth_2d"]["kind"] == "warp_depth_2d"
  assert recs["warp_depth_2d"]["label"] == "warp_depth_2d"


@pytest.mark.slow
def test_pipeline_runs_are_removed_unless_kept(tiny, tmp_path):
  """eval.keep_runs=False (the default) removes W/runs/{m}/{s}/ once the record is
  written, keeping what the tables and the report read; True keeps the run's workdir.
  The record is the same either way."""
  assert eval_replica20.get_config().eval.keep_runs is False
  p = tiny["config"].pipeline.copy_and_resolve_references()  # the fixture's stays as it is
  p.schedule.angles = (20.0,)  # one pose at 64x36, as tests/tiny_runs.py
  method = evaluation.method_from_config("flashdreamer", eval_replica20.method("pipeline"))
  recs = {}
  for keep in (False, True):
    w = tmp_path / f"keep{keep}"
    ev = evaluation.SceneEvaluator(str(tiny["data"]), str(w), TINY_ANGLES,
                                   consistency=SETTINGS, log=lambda m: None, keep_runs=keep)
    recs[keep] = ev.run(p, method, "5", seed=0)
    assert os.path.isfile(evaluation.record_path(str(w), "flashdreamer", "5"))
    for a in TINY_ANGLES:
      assert os.path.isfile(evaluation.result_path(str(w), "flashdreamer", a, "5"))
    assert (w / "runs").exists() == keep
    if keep:
      assert (w / "runs" / "flashdreamer" / "5" / "scene.ply").is_file()
  for r in recs.values():
    r.pop("timing_s")
    r.pop("pipeline_timing_s")
  assert recs[False] == recs[True]
  # The kinds after a pipeline run of the same config start from its R0 (predicted once
  # a scene): the very scene, caption and depth a fresh prediction gives.
  r0_method = evaluation.method_from_config("r0_only", eval_replica20.method("r0_only"))
  cfg = ev.scene_config(p, r0_method, "5")
  shared = ev.make(cfg, r0_method, "")
  view = inputs.load_input(cfg.input, [])
  fresh, depth0 = stages.initial_scene(cfg, view, stages.make_predictor(cfg))
  for field in ("means", "quats", "log_scales", "opacity_logits", "sh", "valid"):
    np.testing.assert_array_equal(getattr(shared.r0, field), getattr(fresh, field), field)
  np.testing.assert_array_equal(shared.depth0, depth0)
  np.testing.assert_array_equal(shared.view.image, view.image)
  assert shared.caption == recs[True]["caption"]
  assert ev.make(cfg, r0_method, "") is shared  # and the next kind of the config likewise
