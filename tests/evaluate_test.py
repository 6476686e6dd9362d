"""experiments/evaluate.py and merge_results.py end to end: outputs, shards, bad data."""

import importlib.util
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

import strict_json
from configs import eval_replica20
from fd_jax import cli
from fd_jax.completion import reproject
from fd_jax.data import inputs, replica
from fd_jax.errors import UserError
from fd_jax.evaluation import runner as evaluation
from fd_jax.evaluation import view_consistency
from fd_jax.splatting import camera

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EVALUATE = os.path.join(ROOT, "experiments", "evaluate.py")
MERGE = os.path.join(ROOT, "experiments", "merge_results.py")
CONFIG = f"{ROOT}/configs/eval_replica20.py:smoke"
FAST = ["--config.pipeline.input.width=64", "--config.pipeline.input.height=36",
        "--config.eval.angles=(-10,20)", "--config.metrics.fid_extractor=auto"]


def _run(program, *args):
  cmd = [sys.executable, program, f"--config={CONFIG}", *args]
  return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=900)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
  root = tmp_path_factory.mktemp("replica")
  replica.write_synthetic_suite(str(root), [7, 8, 9], width=120, height=68, supersample=1)
  return root


def _has_inception_fid() -> bool:
  from fd_jax.evaluation import features  # pylint: disable=g-import-not-at-top
  if importlib.util.find_spec("torch") is None:
    return False
  try:
    features.fid_weights_path()
    return True
  except UserError:
    return False


@pytest.fixture(scope="module")
def smoke_evaluation(data, tmp_path_factory):
  """One evaluation of the full pipeline and R0 on scenes 7 and 8 (every test reading an
  evaluation's outputs shares it), at -10, 10 and 20 degrees: the pair 10/20 shares rays
  that I0 did not see (consistency has pixels to count)."""
  w = tmp_path_factory.mktemp("smoke_eval") / "eval"
  fast = [f for f in FAST if not f.startswith("--config.eval.angles=")]
  proc = _run(EVALUATE, f"--workdir={w}", f"--config.data.root={data}",
              "--config.data.scenes=7,8", "--config.methods=flashdreamer,r0_only",
              "--config.pipeline.schedule.angles=(20,-10)", "--config.eval.angles=(-10,10,20)",
              *fast)
  assert proc.returncode == 0, proc.stderr[-3000:]
  return w


@pytest.mark.slow
def test_full_pipeline_method_writes_results_records_and_table(smoke_evaluation):
  w = smoke_evaluation
  for m in ("flashdreamer", "r0_only"):
    for a in ("-10", "+20"):
      for s in ("7", "8"):
        assert Image.open(w / "results" / m / a / f"{s}.png").size == (120, 68)
  assert not (w / "runs").exists()  # eval.keep_runs=False: the pipeline's workdirs removed
  table = json.loads((w / "table.json").read_text())
  cell = table["flashdreamer"]["+20"]
  assert cell["n"] == 2
  if _has_inception_fid():  # metrics.fid_extractor=auto: FID where its weights are
    assert np.isfinite(cell["fid"]) and cell["fid"] >= 0
  else:
    assert cell["fid"] is None and cell["kid"] is None
  assert cell["clip"] is None  # no CLIP model configured
  # The full pipeline fills what R0 leaves black: better in the hole.
  assert cell["psnr_hole"] > table["r0_only"]["+20"]["psnr_hole"] + 3
  record = json.loads((w / "records" / "flashdreamer" / "7.json").read_text())
  assert record["kind"] == "pipeline" and record["timing_s"] > 0
  md = (w / "table.md").read_text()
  assert "| flashdreamer |" in md and "n/a" in md
  assert (w / "plot.png").is_file()


@pytest.mark.slow
def test_pipeline_views_are_consistent_and_per_view_noise_is_not(data, smoke_evaluation):
  """The completed scene rendered at 10 and 20 degrees agrees with itself where I0 saw
  nothing (issue #25's target: at least 30 dB); the same views with independent noise
  in that region (a deliberately inconsistent method) score far lower."""
  w = smoke_evaluation
  cam = inputs.dataset_camera(eval_replica20.get_config().pipeline.input, 120, 68)
  angles = (-10.0, 10.0, 20.0)
  cams = [camera.rotate_yaw(cam, a) for a in angles]
  unseen = [reproject.unseen_by([cam], c) for c in cams]
  settings = view_consistency.ConsistencySettings(2, 0.02, 15, "medium")
  rng = np.random.default_rng(0)
  for s in ("7", "8"):
    c = json.loads((w / "records" / "flashdreamer" / f"{s}.json").read_text())["consistency"]
    assert c["pairs"] == ["-10/+10", "+10/+20"]
    pair = c["reprojection"]["+10/+20"]
    assert pair["pixels"] > 100 and np.isfinite(pair["psnr"]) and pair["psnr"] > 30.0, pair
    # Flow EPE is read on the 10-degree step: over the 20-degree jump -10/+10 (25 px at
    # 120x68, flat walls) DIS flips between solutions: scene 7 0.78 px, and 15.7 px with
    # predictor.second_layer_edge_ratio 0.05, whose renders differ from it by 3/255 on
    # average; the yaw tables show ~20 px there for every method.
    assert 0 <= c["flow_epe"]["+10/+20"] < 1.0  # measured 0.23-0.26 px
    assert c["flow_epe"]["mean"] == pytest.approx(
        (c["flow_epe"]["-10/+10"] + c["flow_epe"]["+10/+20"]) / 2)
    views = [np.asarray(Image.open(w / "results" / "flashdreamer" / evaluation.angle_key(a)
                                   / f"{s}.png"), np.float32) / 255.0 for a in angles]
    noisy = [np.where(u[..., None], rng.uniform(size=v.shape), v).astype(np.float32)
             for u, v in zip(unseen, views)]
    bad = view_consistency.view_consistency(["-10", "+10", "+20"], noisy, cams, unseen,
                                            homography_for_rotations=True, settings=settings)
    assert bad["reprojection"]["+10/+20"]["psnr"] < pair["psnr"] - 15
    r0 = json.loads((w / "records" / "r0_only" / f"{s}.json").read_text())["consistency"]
    assert r0["reprojection"]["+10/+20"]["pixels"] < pair["pixels"]  # R0 made up nothing
  table = json.loads((w / "table.json").read_text())
  cell = table["consistency"]["flashdreamer"]["reprojection"]["+10/+20"]
  assert cell["n"] == 2 and cell["psnr"] > 30.0
  md = (w / "table.md").read_text()
  assert "**consistency: reprojection PSNR**" in md and "| method | -10/+10 | +10/+20 |" in md
  assert 'data-measure="flow_epe"' in (w / "report.html").read_text()


@pytest.mark.slow
def test_smoke_evaluation_writes_strict_json(smoke_evaluation):
  docs = strict_json.all_json(str(smoke_evaluation))
  assert "table.json" in docs and "records/flashdreamer/7.json" in docs
  assert all(abs(x) < 1e300 for d in docs.values() for x in strict_json.numbers(d))


def _leaves(tree, prefix=""):
  """{'a/b/0': leaf} of nested dicts and lists."""
  items = tree.items() if isinstance(tree, dict) else enumerate(tree)
  out = {}
  for k, v in items:
    if isinstance(v, (dict, list)):
      out.update(_leaves(v, f"{prefix}{k}/"))
    else:
      out[f"{prefix}{k}"] = v
  return out


@pytest.mark.slow
def test_shards_merge_to_the_single_run_table(data, tmp_path):
  methods = "--config.methods=r0_only,warp_inpaint_2d"
  single, sharded = tmp_path / "single", tmp_path / "sharded"
  proc = _run(EVALUATE, f"--workdir={single}", f"--config.data.root={data}", methods, *FAST)
  assert proc.returncode == 0, proc.stderr[-3000:]
  for i in range(2):
    proc = _run(EVALUATE, f"--workdir={sharded}", f"--config.data.root={data}", methods,
                f"--config.eval.shard_index={i}", "--config.eval.num_shards=2", *FAST)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "merge_results" in proc.stdout
    assert not (sharded / "table.json").exists()
    if i == 0:  # a missing shard is named by the merger
      proc = _run(MERGE, f"--workdir={sharded}", methods, *FAST)
      assert proc.returncode == 2 and "has no record for scene(s) 8" in proc.stderr
      assert "Traceback" not in proc.stderr
  assert sorted(os.listdir(sharded / "records" / "r0_only")) == ["7.json", "8.json", "9.json"]
  proc = _run(MERGE, f"--workdir={sharded}", methods, *FAST)
  assert proc.returncode == 0, proc.stderr[-3000:]
  a = json.loads((single / "table.json").read_text())
  b = json.loads((sharded / "table.json").read_text())
  assert a.keys() == b.keys()
  ca, cb = _leaves(a.pop("consistency")), _leaves(b.pop("consistency"))
  assert ca.keys() == cb.keys() and len(ca) > 10
  for k, v in ca.items():
    assert cb[k] == (v if v is None or isinstance(v, str) else pytest.approx(v, rel=1e-6)), k
  for m in a:
    for angle in a[m]:
      for k, v in a[m][angle].items():
        if v is None:
          assert b[m][angle][k] is None
        else:
          assert b[m][angle][k] == pytest.approx(v, rel=1e-6), (m, angle, k)
  assert a["warp_inpaint_2d"]["-10"]["n"] == 3


def _copy_layout(src, dst):
  import shutil  # pylint: disable=g-import-not-at-top
  shutil.copytree(src, dst)
  return dst


def _damaged(data, tmp_path, damage):
  root = tmp_path / "data"
  if damage == "empty":
    (root / "input").mkdir(parents=True)
  elif damage != "no_root":
    _copy_layout(data, root)
    if damage == "missing_gt":
      os.remove(root / "gt" / "20" / "8_6.jpg")
    else:
      Image.fromarray(np.zeros((30, 50, 3), np.uint8)).save(root / "gt" / "-10" / "9_3.jpg")
  return root


def _evaluate_in_process(workdir, overrides):
  """What experiments/evaluate.py does (`cli.check_workdir`, then `runner.run`)."""
  config = eval_replica20.get_config("smoke")
  config.update_from_flattened_dict(overrides)
  with pytest.raises(UserError) as info:
    cli.check_workdir(str(workdir))
    evaluation.run(config, str(workdir))
  return " ".join(str(info.value).split())  # what cli.fail prints after "error: "


_FAST = {"pipeline.input.width": 64, "pipeline.input.height": 36, "eval.angles": (-10.0, 20.0),
         "metrics.fid_extractor": "auto"}


@pytest.mark.parametrize("damage,message", [
    ("missing_gt", "missing file {root}/gt/20/8_6.jpg (scene 8)"),
    ("size", "{root}/gt/-10/9_3.jpg is 50x30 but"),
    ("empty", "{root} has no input/{{scene}}_4.jpg images: it is empty or not in the "
              "Replica-20 layout"),
    ("no_root", "data.root '{root}' is not a folder"),
])
def test_bad_data_is_a_user_error_and_writes_nothing(data, tmp_path, damage, message):
  root = _damaged(data, tmp_path, damage)
  w = tmp_path / "eval"
  got = _evaluate_in_process(w, {**_FAST, "data.root": str(root)})
  assert message.format(root=root) in got
  assert not w.exists()


def test_bad_data_through_the_program_is_one_line_exit_2(data, tmp_path):
  root = _damaged(data, tmp_path, "missing_gt")
  w = tmp_path / "eval"
  proc = _run(EVALUATE, f"--workdir={w}", f"--config.data.root={root}", *FAST)
  assert proc.returncode == 2
  lines = proc.stderr.strip().splitlines()
  assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
  assert f"missing file {root}/gt/20/8_6.jpg (scene 8)" in lines[0]
  assert not w.exists()


@pytest.mark.parametrize("overrides,message", [
    ({"eval.angles": (15.0,)}, "subset of the ground-truth angles"),
    ({"eval.shard_index": 3, "eval.num_shards": 2}, "shard_index=3"),
    ({"methods": "flashdreamer,nerf"}, "unknown method 'nerf'"),
    ({"metrics.fid_extractor": "vgg"}, "unknown metrics.fid_extractor 'vgg'"),
    ({"consistency.dis_preset": "slow"}, "unknown consistency.dis_preset 'slow'"),
    ({"consistency.border_px": 40}, "consistency.border_px=40 leaves nothing of the 120x68"),
])
def test_bad_config_values_are_user_errors(data, tmp_path, overrides, message):
  w = tmp_path / "w"
  assert message in _evaluate_in_process(w, {"data.root": str(data), **overrides})
  assert not w.exists()
