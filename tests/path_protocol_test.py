"""The path protocol (fd_jax.evaluation.path_protocol, path_table, configs/eval_paths.py):
paths parsed and checked, ground truth at moved poses, the evaluation along a path."""

import json

import numpy as np
import pytest
from PIL import Image

from configs import eval_paths, eval_replica20, eval_synthetic
from fd_jax.completion import schedule
from fd_jax.data import replica, synthetic
from fd_jax.errors import UserError
from fd_jax.evaluation import metrics, path_protocol, path_table
from fd_jax.evaluation import runner as evaluation


def _paths(*entries):
  c = eval_paths.get_config()
  with c.unlocked():
    c.eval.paths = tuple(entries)
  return path_protocol.eval_paths(c.eval)


def test_config_and_smoke_variant():
  c = eval_paths.get_config("smoke")
  names = [p.name for p in path_protocol.eval_paths(c.eval)]
  assert names == ["forward", "backward", "left", "right", "turn_forward"]
  assert c.methods == "flashdreamer,warp_depth_2d,warp_homography,r0_only"
  assert (c.data.synthetic_width, c.data.synthetic_height, c.data.num_scenes) == (300, 170, 3)
  assert c.pipeline.output.path_video == "off"
  full = eval_paths.get_config()
  assert (full.data.synthetic_width, full.data.synthetic_height) == (600, 340)
  assert (full.pipeline.input.width, full.pipeline.input.height) == (0, 0)  # native size
  # The yaw configs stay on the yaw protocol.
  assert eval_synthetic.get_config().eval.paths == ()
  assert eval_replica20.get_config("smoke").eval.paths == ()


def test_paths_are_poses_in_i0s_frame_named_by_key():
  fwd, turn = _paths("fwd=forward:0.5:2", "tm=turn_right:20:1,forward:0.4:1")
  assert [p.key for p in fwd.poses] == ["ypr+0+0+0_xyz+0+0+0.25", "ypr+0+0+0_xyz+0+0+0.5"]
  assert fwd.spec == "forward:0.5:2"
  # Forward after a 20 degree turn toward +x: the centre moves along the turned axis.
  a = np.radians(20.0)
  np.testing.assert_allclose(turn.poses[1].translation, [0.4 * np.sin(a), 0, 0.4 * np.cos(a)],
                             atol=1e-12)
  assert turn.poses[0].is_pure_rotation and not turn.poses[1].is_pure_rotation
  assert path_protocol.view_names([fwd, turn])[1:3] == ["fwd/ypr+0+0+0_xyz+0+0+0.5",
                                                        "tm/ypr+20+0+0"]


@pytest.mark.parametrize("entry, message", [
    ("forward:0.5:2", "write 'NAME=SPEC'"),
    ("a b=forward:0.5:2", "must be letters, digits"),
    ("o=orbit:20:2", "orbit's pivot depends on each scene's depth"),
    ("w=warp:1:1", "unknown move 'warp'"),
    ("z=forward:0.5", "missing a number of steps"),
    ("back=forward:0.3:1,backward:0.3:1", "returns to I0"),
])
def test_bad_paths_are_one_line_errors_naming_the_entry(entry, message):
  with pytest.raises(UserError, match=message) as e:
    _paths(entry)
  assert "eval.paths entry 1" in str(e.value) and "\n" not in str(e.value)
  with pytest.raises(UserError, match="used twice"):
    _paths("a=left:0.1:1", "a=right:0.1:1")


def test_ground_truth_camera_is_the_pose_camera():
  """replica.camera_at (the data layer's, for the suite's ray tracer) is Pose.camera."""
  cam0 = replica.suite_camera(60, 34)
  for pose in _paths("t=turn_right:20:1,forward:0.4:1,look_up:10:1")[0].poses:
    np.testing.assert_allclose(np.asarray(replica.camera_at(cam0, pose.matrix).viewmat),
                               np.asarray(pose.camera(cam0).viewmat), atol=1e-6)


def test_ray_traced_depth_at_a_moved_pose_lies_on_the_room():
  """The tracer at a general pose (turned, pitched, moved): every pixel centre lifted with
  its depth lies on a room face or a box face (exact ray hits, camera z)."""
  room = synthetic.make_room(3)
  cam0 = replica.suite_camera(64, 36)
  pose = schedule.Pose.yaw(15.0).then(schedule.Pose.pitch(5.0)).translated((0.2, -0.1, 0.3))
  cam = pose.camera(cam0)
  _, depth = synthetic.render_view(room, cam, supersample=1)
  u, v = np.meshgrid(np.arange(64) + 0.5, np.arange(36) + 0.5)
  k = np.array([[float(cam.fx), 0, float(cam.cx)], [0, float(cam.fy), float(cam.cy)], [0, 0, 1]])
  rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(k).T
  local = rays * depth[..., None]
  viewmat = np.asarray(cam.viewmat, np.float64)
  world = (local - viewmat[:3, 3]) @ viewmat[:3, :3]  # R^T (x - t)
  lo = np.concatenate([room.bounds_min[None], room.box_min])
  hi = np.concatenate([room.bounds_max[None], room.box_max])
  gap = np.min(np.abs(world[..., None, :, None] - np.stack([lo, hi], -1)), axis=-1)  # [H,W,K,3]
  inside = np.all((world[..., None, :] >= lo - 1e-3) & (world[..., None, :] <= hi + 1e-3), -1)
  on_face = np.any(inside & (gap.min(-1) < 1e-3), -1)
  assert on_face.mean() > 0.999


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
  """The path protocol end to end (runner.run, in process) on 2 rooms of the tiny suite
  (120x68 views, 64x36 working size, as tests/evaluate_test.py), one sideways path."""
  w = tmp_path_factory.mktemp("paths") / "eval"
  c = eval_paths.get_config("smoke")
  with c.unlocked():
    c.eval.paths = ("left=left:0.3:2",)
    c.data.synthetic_count, c.data.num_scenes = 2, 0
    c.data.synthetic_width, c.data.synthetic_height = 120, 68
    c.data.synthetic_supersample = 1
    c.pipeline.input.width, c.pipeline.input.height = 64, 36
    c.metrics.fid_extractor = ""
  table = evaluation.run(c, str(w))
  return w, table, path_protocol.eval_paths(c.eval)[0]


def test_records_images_and_truth_are_named_by_pose(evaluated):
  w, _, path = evaluated
  keys = [p.key for p in path.poses]
  for m in ("flashdreamer", "warp_depth_2d", "warp_homography", "r0_only"):
    for s in ("100", "101"):
      rec = json.loads((w / "records" / m / f"{s}.json").read_text())
      entry = rec["paths"]["left"]
      assert entry["spec"] == "left:0.3:2" and list(entry["views"]) == keys
      assert entry["consistency"]["pairs"] == [f"0/{keys[0]}", f"{keys[0]}/{keys[1]}"]
      for k in keys:
        assert Image.open(w / "results" / m / "left" / k / f"{s}.png").size == (120, 68)
        assert (w / "suite" / "poses" / k / f"{s}.jpg").is_file()
  assert set(json.loads((w / "records" / "flashdreamer" / "100.json").read_text())[
      "pipeline_timing_s"]) == {"left"}
  # The loop's own workdirs (runs/{m}/{s}/{path}/) go once the record is written
  # (eval.keep_runs=False, the default).
  assert not (w / "runs").exists()


def test_the_depth_warp_predicts_the_moved_truth_where_i0_saw_it(evaluated):
  """At 0.3 m sideways the exact depth warp matches the ray-traced truth on the pixels it
  did not fill, the rotation-only homography does not (it ignores the translation)."""
  w, _, path = evaluated
  key = path.poses[-1].key
  load = lambda p: np.asarray(Image.open(p), np.float32) / 255.0
  truth = load(w / "suite" / "poses" / key / "100.jpg")
  depth_warp = load(w / "results" / "warp_depth_2d" / "left" / key / "100.png")
  homography = load(w / "results" / "warp_homography" / "left" / key / "100.png")
  r0 = load(w / "results" / "r0_only" / "left" / key / "100.png")
  seen = r0.max(-1) > 0.02  # where R0, placed on I0's depth, covers the view
  assert seen.mean() > 0.7
  got = float(metrics.psnr(depth_warp, truth, seen))
  assert got > 24.0, got
  assert got > float(metrics.psnr(homography, truth, seen)) + 4.0


def test_table_has_a_block_per_path(evaluated):
  w, table, path = evaluated
  keys = [p.key for p in path.poses]
  assert table["protocol"] == "paths" and list(table["paths"]) == ["left"]
  entry = table["paths"]["left"]
  assert entry["views"] == keys
  assert list(entry["methods"]) == ["flashdreamer", "warp_depth_2d", "warp_homography",
                                    "r0_only"]
  for cells in entry["methods"].values():
    assert all(cells[k]["n"] == 2 and cells[k]["fid"] is None for k in keys)
  # The completed scene fills what R0 leaves black.
  assert (entry["methods"]["flashdreamer"][keys[1]]["psnr"]
          > entry["methods"]["r0_only"][keys[1]]["psnr"] + 2.0)
  cons = table["consistency"]["left"]["flashdreamer"]
  assert cons["n"] == 2 and cons["pairs"][1] == f"{keys[0]}/{keys[1]}"
  assert json.loads((w / "table.json").read_text()) == json.loads(json.dumps(table))
  md = (w / "table.md").read_text()
  assert "### path `left` (`left:0.3:2`; n = 2)" in md and "consistency: flow EPE" in md
  assert "path left (left:0.3:2)" in (w / "report.html").read_text()
  assert path_table.assemble(str(w), ["r0_only"], [path], extractor=None)["paths"]["left"][
      "methods"]["r0_only"] == entry["methods"]["r0_only"]
  assert not (w / "plot.png").exists()
