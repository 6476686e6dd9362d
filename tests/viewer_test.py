"""The run viewer: splat conversion, run loading, the viser scene, view.py, the browser.

The run fixture is a real smoke run of the pipeline with the default outputs
(cameras.json, input.png, steps/*.png, scene.ply; each step's scene as a count of the
final scene's Gaussians); tests/outputs_test.py checks the other `output.step_scenes`.
"""

import json
import os
import shutil
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

from fd_jax.completion import masking, merge, predictor
from fd_jax.completion import schedule as schedule_lib
from fd_jax.data import writers
from fd_jax.data import synthetic
from fd_jax.errors import UserError
from fd_jax.splatting import camera as camera_lib
from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import rasterizer
from fd_jax.viewer import run as run_lib
from fd_jax.viewer import splats

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _save_scene(path, scene):
  scene = gs.compact(scene)
  writers.save_npz(path, sh_degree=scene.sh_degree,
                  **{k: getattr(scene, k) for k in splats.SCENE_KEYS})


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
  """A real run of the pipeline (the smoke config: the embedded room at 128x72, two
  poses), as `experiments/complete_scene.py` writes it."""
  from configs import default  # pylint: disable=g-import-not-at-top
  from fd_jax.completion import pipeline  # pylint: disable=g-import-not-at-top
  c = default.get_config("smoke")
  c.output.turntable = False
  c.caption.prompt = "a small test room with pictures on the walls"
  w = str(tmp_path_factory.mktemp("run") / "run")
  pipeline.run(c, w)
  return w


# -- splats.to_viser ----------------------------------------------------------------------


def test_to_viser_activates_and_drops_invalid_slots():
  rng = np.random.default_rng(0)
  n = 5
  quats = rng.normal(size=(n, 4)) * 3.0  # not unit: normalised inside
  log_scales = rng.normal(size=(n, 3)) - 2.0
  sh = rng.normal(size=(n, 4, 3))
  logits = rng.normal(size=(n,))
  valid = np.array([True, False, True, True, False])
  scene = gs.make_scene(means=rng.normal(size=(n, 3)), quats=quats, log_scales=log_scales,
                        opacity_logits=logits, sh=sh, valid=valid, sh_degree=1)
  centers, covs, rgbs, opacities = splats.to_viser(scene)
  keep = np.flatnonzero(valid)
  assert centers.shape == (3, 3) and covs.shape == (3, 3, 3)
  assert rgbs.shape == (3, 3) and opacities.shape == (3, 1)
  np.testing.assert_allclose(centers, np.asarray(scene.means)[keep], rtol=1e-6)
  np.testing.assert_allclose(opacities[:, 0], 1 / (1 + np.exp(-logits[keep])), rtol=1e-5)
  np.testing.assert_allclose(rgbs, np.clip(0.28209479177387814 * sh[keep, 0] + 0.5, 0, 1),
                             rtol=1e-5, atol=1e-7)
  for j, i in enumerate(keep):
    # Independent reference: scipy-free rotation of a wxyz quaternion, then R S S R^T.
    w, x, y, z = quats[i] / np.linalg.norm(quats[i])
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    s = np.exp(log_scales[i])
    np.testing.assert_allclose(covs[j], r @ np.diag(s * s) @ r.T, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(covs[j], covs[j].T, atol=1e-9)


def test_to_viser_axis_aligned_scales_and_xyzw_mixup_would_show():
  # A 90 degree rotation about z (wxyz = (c, 0, 0, c)) swaps the x and y variances;
  # reading it as xyzw would rotate about x and swap y and z instead.
  c = np.sqrt(0.5)
  scene = gs.make_scene(means=np.zeros((1, 3)), quats=[[c, 0, 0, c]],
                        scales=[[0.1, 0.2, 0.3]], opacities=[0.5], colors=[[1.2, 0.5, -0.1]])
  _, covs, rgbs, opacities = splats.to_viser(scene)
  np.testing.assert_allclose(np.diag(covs[0]), [0.04, 0.01, 0.09], atol=1e-6)
  np.testing.assert_allclose(rgbs[0], [1.0, 0.5, 0.0], atol=1e-6)  # clipped to [0, 1]
  np.testing.assert_allclose(opacities[0], [0.5], atol=1e-6)


def test_load_npz_round_trip_and_errors(tmp_path):
  scene = gs.make_scene(means=np.ones((4, 3)), colors=np.full((4, 3), 0.3), sh_degree=1)
  _save_scene(str(tmp_path / "s.npz"), scene)
  back = splats.load_npz(str(tmp_path / "s.npz"))
  assert back.sh_degree == 1 and back.capacity == 4
  np.testing.assert_array_equal(np.asarray(back.sh), np.asarray(scene.sh))
  with pytest.raises(UserError, match="missing"):
    splats.load_npz(str(tmp_path / "nope.npz"))
  np.savez(tmp_path / "bad.npz", means=np.zeros((2, 3)))
  with pytest.raises(UserError, match="not a fd_jax scene"):
    splats.load_npz(str(tmp_path / "bad.npz"))


# -- run loading ---------------------------------------------------------------------------


def test_load_run_reads_frames_and_names_problems(run_dir, tmp_path):
  run = run_lib.load_run(run_dir)
  assert (run.width, run.height) == (128, 72)
  assert [f.tag for f in run.frames] == ["input", "+10", "-10"]
  assert run.yaw_range == (-10.0, 10.0)
  assert run.caption.startswith("a small test room")
  assert set(run.frames[1].images) == {"mask", "inpainted"}  # output.step_images default
  assert run.final_scene.endswith("scene.ply")  # no scene.npz by default
  assert [f.scene_count for f in run.frames] == [2 * 128 * 72, *[f.scene_count for f in
                                                                 run.frames[1:]]]
  assert run.frames[0].scene_count < run.frames[1].scene_count < run.frames[2].scene_count
  cam = run.camera(run.frames[1])
  np.testing.assert_allclose(np.asarray(cam.viewmat), run.frames[1].viewmat, atol=1e-6)
  with pytest.raises(UserError, match="not a run .*cameras.json"):
    run_lib.load_run(str(tmp_path))
  with pytest.raises(UserError, match="not a folder"):
    run_lib.load_run(str(tmp_path / "missing"))
  broken = tmp_path / "broken"
  shutil.copytree(run_dir, broken)
  data = json.load(open(os.path.join(run_dir, "cameras.json"), encoding="utf-8"))
  data["frames"][1]["mask"] = "steps/nope.png"
  (broken / "cameras.json").write_text(json.dumps(data))
  with pytest.raises(UserError, match="steps/nope.png is missing"):
    run_lib.load_run(str(broken))


def test_load_run_reads_a_pose_that_is_not_a_yaw(run_dir, tmp_path):
  """A general pose's frame (schedule.Pose.pitch: yaw_deg null) loads, is labelled a
  pose, and stays out of the yaw slider's range."""
  data = json.load(open(os.path.join(run_dir, "cameras.json"), encoding="utf-8"))
  data["frames"][2].update(tag="ypr+0+8+0", yaw_deg=None)
  other = tmp_path / "general"
  shutil.copytree(run_dir, other)
  (other / "cameras.json").write_text(json.dumps(data))
  run = run_lib.load_run(str(other))
  assert run.frames[2].yaw_deg is None
  assert run.frames[2].label == "step 2: pose ypr+0+8+0"
  assert run.frames[1].label == "step 1: yaw +10"
  assert run.yaw_range == (0.0, 10.0)


def test_run_cameras_as_transforms_json_read_back(run_dir, tmp_path):
  """A real run's cameras.json -> transforms.json (completion.path_video) -> the
  trajectory reader gives back the cameras the viewer loads, and the image files."""
  from fd_jax.completion import path_video
  from fd_jax.data import trajectory
  data = json.load(open(os.path.join(run_dir, "cameras.json"), encoding="utf-8"))
  path = str(tmp_path / "transforms.json")
  path_video.write_transforms(path, data)
  back = trajectory.read_transforms(path)
  run = run_lib.load_run(run_dir)
  assert len(back) == len(run.frames) == 3
  for rec, frame in zip(back, run.frames):
    np.testing.assert_allclose(rec.viewmat, frame.viewmat, atol=1e-6)
    np.testing.assert_allclose(np.asarray(rec.camera().K), run.K, atol=1e-5)
  files = [f["file_path"] for f in json.load(open(path, encoding="utf-8"))["frames"]]
  assert files[0] == "input.png" and files[1].endswith("_inpainted.png")
  assert all(os.path.isfile(os.path.join(run_dir, f)) for f in files)


# -- layout: frustum size, the first view, the drawn path --------------------------------

_FOV = 2 * np.arctan(36 / 60.0)  # vertical field of view of a 128x72 camera with fy = 60


def _wall_scene():
  """Splat centres on a wall 4 m ahead of I0 that fills its 128x72 view (fx = fy = 60),
  and the cameras of a yaw fan plus a move backward (I0 first)."""
  x, y = np.meshgrid(np.linspace(-4.3, 4.3, 41), np.linspace(-2.4, 2.4, 21))
  centers = np.stack([x.ravel(), y.ravel(), np.full(x.size, 4.0)], -1)
  poses = [schedule_lib.Pose.yaw(0.0), schedule_lib.Pose.yaw(10.0),
           schedule_lib.Pose.yaw(-10.0), schedule_lib.Pose.yaw(0.0).backward(0.5)]
  return centers, [p.matrix for p in poses]


def _look_at_viewmat(view):
  """World-to-camera (OpenCV axes) of a viewer camera at `position` looking at `look_at`
  with `up` (built here independently of the viewer)."""
  z = view.look_at - view.position
  z /= np.linalg.norm(z)
  x = np.cross(z, view.up)
  x /= np.linalg.norm(x)
  y = np.cross(z, x)
  r = np.stack([x, y, z])  # rows: the camera's axes
  out = np.eye(4)
  out[:3, :3], out[:3, 3] = r, -r @ view.position
  return out


def _frustum_vertices(c2w, scale, fov, aspect):
  """Apex and the four image corners of a viser frustum (the image at `scale` ahead)."""
  h = np.tan(fov / 2)
  corners = [np.array([sx * h * aspect, sy * h, 1.0]) * scale for sx in (-1, 1)
             for sy in (-1, 1)]
  return np.array([c2w[:3, 3]] + [c2w[:3, :3] @ c + c2w[:3, 3] for c in corners])


def _screen_fraction(points, viewmat, fov, aspect):
  """Fraction of the view's area that the bounding box of `points` covers (clipped to
  the view), and whether every point is in front of the camera."""
  cam = points @ viewmat[:3, :3].T + viewmat[:3, 3]
  if np.any(cam[:, 2] <= 1e-6):
    return 1.0, False
  h = np.tan(fov / 2)
  u = np.clip(cam[:, 0] / cam[:, 2] / (h * aspect), -1, 1)
  v = np.clip(cam[:, 1] / cam[:, 2] / h, -1, 1)
  return float((u.max() - u.min()) * (v.max() - v.min()) / 4.0), True


def test_layout_scales_frustums_to_the_scene():
  from fd_jax.viewer import layout
  centers, c2ws = _wall_scene()
  depth = layout.scene_depth(centers, c2ws[0])
  assert depth == pytest.approx(np.median(np.linalg.norm(centers, axis=-1)))
  assert 4.0 < depth < np.sqrt(4 ** 2 + 4.3 ** 2 + 2.4 ** 2)
  assert layout.frustum_scale(depth) == pytest.approx(layout.FRUSTUM_FRACTION * depth)
  # A scene twice as far gets frustums twice as large.
  assert layout.frustum_scale(layout.scene_depth(2 * centers, c2ws[0])) == pytest.approx(
      2 * layout.frustum_scale(depth))
  assert layout.scene_depth(np.zeros((0, 3)), c2ws[0]) == 1.0


def test_layout_first_view_is_set_back_and_shows_the_scene():
  from fd_jax.viewer import layout
  centers, c2ws = _wall_scene()
  depth = layout.scene_depth(centers, c2ws[0])
  scale = layout.frustum_scale(depth)
  view = layout.initial_view(c2ws, centers, fov=_FOV)
  # Behind the rearmost camera (z = -0.5) and above the highest (y = 0; up is -y).
  np.testing.assert_allclose(view.position, [0.0, -layout.RAISE_FRACTION * depth,
                                             -0.5 - layout.SETBACK_FRACTION * depth])
  np.testing.assert_allclose(view.look_at, [0.0, 0.0, 4.0])  # the wall's centre
  np.testing.assert_allclose(view.up, [0.0, -1.0, 0.0])
  assert view.fov == _FOV
  viewmat = _look_at_viewmat(view)
  aspect = 128 / 72
  # Every frustum is wholly in front of the first view and all together small in it ...
  vertices = np.concatenate([_frustum_vertices(c2w, scale, _FOV, aspect) for c2w in c2ws])
  frustums, in_front = _screen_fraction(vertices, viewmat, _FOV, aspect)
  assert in_front and frustums < 0.06, frustums
  # ... while the wall covers a large part of it.
  wall, in_front = _screen_fraction(centers, viewmat, _FOV, aspect)
  assert in_front and wall > 0.3, wall
  # Today's placement failed this: the view at I0 sits on I0's frustum's apex.
  at_i0 = layout.View(np.zeros(3), np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0]),
                      _FOV)
  assert not _screen_fraction(_frustum_vertices(c2ws[0], 0.15 * depth, _FOV, aspect),
                              _look_at_viewmat(at_i0), _FOV, aspect)[1]


def test_layout_general_pose_path_sets_the_view_back_along_i0():
  """A world that is not I0's frame: the first view is set back along I0's own axes."""
  from fd_jax.viewer import layout
  centers, c2ws = _wall_scene()
  rng = np.random.default_rng(0)  # skewed clutter: a per-axis median would move
  centers = np.concatenate([centers, rng.exponential(size=(300, 3)) + [0.0, 0.0, 3.0]])
  move = schedule_lib.Pose.yaw(30.0).then(schedule_lib.Pose.pitch(20.0)).translated(
      (1.0, 2.0, 3.0)).matrix  # world <- I0
  moved = [move @ m for m in c2ws]
  world_centers = centers @ move[:3, :3].T + move[:3, 3]
  a = layout.initial_view(c2ws, centers, fov=_FOV)
  b = layout.initial_view(moved, world_centers, fov=_FOV)
  # (Pose.yaw's rotations are float32 values: orthonormal to ~1e-8.)
  np.testing.assert_allclose(b.position, move[:3, :3] @ a.position + move[:3, 3], atol=1e-6)
  np.testing.assert_allclose(b.look_at, move[:3, :3] @ a.look_at + move[:3, 3], atol=1e-6)
  np.testing.assert_allclose(b.up, move[:3, :3] @ a.up, atol=1e-6)


def test_layout_path_runs_through_the_frustum_images_in_order():
  from fd_jax.viewer import layout
  _, c2ws = _wall_scene()
  yaws = c2ws[:3]  # a pure-rotation path: every centre at I0's
  seg = layout.path_segments(yaws, 0.3, fov=_FOV)
  n = layout.PATH_SAMPLES_PER_SEGMENT
  assert seg.shape == (2 * n, 2, 3)
  np.testing.assert_array_equal(seg[1:, 0], seg[:-1, 1])  # one polyline
  # Just above the top edge of each frustum's image (0.3 ahead, 0.3 tan(fov/2) up), in
  # visiting order.
  above = 0.3 * (1 + layout.PATH_LIFT) * np.tan(_FOV / 2)
  for k, c2w in enumerate(yaws):
    point = seg[k * n, 0] if k < 2 else seg[-1, 1]
    np.testing.assert_allclose(point, 0.3 * c2w[:3, 2] - above * c2w[:3, 1], atol=1e-12)
  # Rotations about I0's centre: an arc around it, not a point.
  np.testing.assert_allclose(np.linalg.norm(seg.reshape(-1, 3), axis=-1),
                             np.hypot(0.3, above), atol=1e-12)
  np.testing.assert_allclose(seg[:, :, 1], -above, atol=1e-7)  # yaw keeps the height
  translated = layout.path_segments([c2ws[0], c2ws[3]], 0.3, fov=_FOV)
  np.testing.assert_allclose(translated[-1, 1], [0.0, -above, -0.5 + 0.3], atol=1e-12)
  assert layout.path_segments(c2ws[:1], 0.3, fov=_FOV).shape == (0, 2, 3)


# -- the viser scene (a live server, no browser) ------------------------------------------


def _viser_or_skip():
  return pytest.importorskip("viser", reason="the [viewer] extra (viser) is not installed")


def test_camera_pose_inverts_the_viewmat(run_dir):
  _viser_or_skip()
  from fd_jax.viewer import scene as scene_lib
  import viser.transforms as vtf
  run = run_lib.load_run(run_dir)
  cam = camera_lib.move_backward(run.camera(run.frames[1]), 0.3)
  wxyz, position, fov = scene_lib.camera_pose(cam)
  c2w = np.eye(4)
  c2w[:3, :3], c2w[:3, 3] = vtf.SO3(wxyz).as_matrix(), position
  np.testing.assert_allclose(c2w @ np.asarray(cam.viewmat), np.eye(4), atol=1e-5)
  assert fov == pytest.approx(2 * np.arctan(36 / float(cam.fy)))


def test_viewer_builds_every_scene_and_switches(run_dir):
  _viser_or_skip()
  from fd_jax import viewer
  server, view = viewer.serve(run_dir, port=0)
  try:
    keys = [c.key for c in view.choices]
    assert keys == ["final", "00_input", "01_+10", "02_-10"]
    assert view.current == "final" and view._nodes["final"].visible
    view.gui["scene"].value = "R0 (input only)"  # as the dropdown would
    view.show_scene("00_input")
    assert not view._nodes["final"].visible and view._nodes["00_input"].visible
    assert len(view.splats("00_input")[0]) == 2 * 128 * 72  # R0: 2 layers
    assert len(view.splats("final")[0]) > len(view.splats("00_input")[0])
    assert sorted(view._frustums) == [0, 1, 2]
    # Frustums scaled to the scene, the first view set back (fd_jax.viewer.layout).
    from fd_jax.viewer import layout
    centers = view.splats("final")[0]
    depth = layout.scene_depth(centers, np.eye(4))
    assert view._frustum_scale == pytest.approx(layout.FRUSTUM_FRACTION * depth)
    assert view._frustums[0][0].scale == pytest.approx(view._frustum_scale)
    assert server.initial_camera.position[2] == pytest.approx(
        -layout.SETBACK_FRACTION * depth, rel=1e-5)  # behind I0 (the world is I0's frame)
    assert server.initial_camera.position[1] < 0  # above (up is -y)
    # The path: I0 -> +10 -> -10, joined in visiting order.
    points = view.path.points
    assert points.shape == (2 * layout.PATH_SAMPLES_PER_SEGMENT, 2, 3)
    s = view._frustum_scale
    top = s * (1 + layout.PATH_LIFT) * np.tan(view.initial_view.fov / 2)
    for k, j in ((0, 0), (1, layout.PATH_SAMPLES_PER_SEGMENT)):
      np.testing.assert_allclose(points[j, 0], s * view.c2ws[k][:3, 2]
                                 - top * view.c2ws[k][:3, 1], atol=1e-5)
    np.testing.assert_allclose(points[-1, 1], s * view.c2ws[2][:3, 2]
                               - top * view.c2ws[2][:3, 1], atol=1e-5)
    view.set_cameras_visible(False)
    assert not view.path.visible and not view._frustums[1][0].visible
    view.set_cameras_visible(True)
    view.set_image_kind("mask")
    mask = view._frustums[1][0].image
    assert mask.shape == (72, 128, 3) and set(np.unique(mask)) <= {0, 255}
    assert view.gui["yaw"].min == -10.0 and view.gui["yaw"].max == 10.0
    yawed = view.yaw_camera(10.0)
    np.testing.assert_allclose(np.asarray(yawed.viewmat), run_lib.load_run(run_dir)
                               .frames[1].viewmat, atol=1e-6)
    with pytest.raises(ValueError, match="unknown scene"):
      view.show_scene("nope")
  finally:
    server.stop()


def test_viewer_draws_a_general_pose_path(run_dir, tmp_path):
  """A run whose second pose is not a yaw (pitched and moved: yaw_deg null in
  cameras.json): its frustum sits at its own centre, the path ends at its image, the
  first view is set back behind its centre, the yaw slider ignores it."""
  _viser_or_skip()
  from fd_jax import viewer
  from fd_jax.viewer import layout
  data = json.load(open(os.path.join(run_dir, "cameras.json"), encoding="utf-8"))
  run = run_lib.load_run(run_dir)
  pose = schedule_lib.Pose.pitch(8.0).translated((0.1, 0.0, -0.2))
  cam = pose.camera(run.camera(run.frames[0]))
  data["frames"][2].update(tag=pose.file_tag, yaw_deg=None,
                           viewmat=np.asarray(cam.viewmat, np.float64).tolist())
  other = tmp_path / "general"
  shutil.copytree(run_dir, other)
  (other / "cameras.json").write_text(json.dumps(data))
  server, view = viewer.serve(str(other), port=0)
  try:
    centre = np.asarray(pose.translation)  # moved along its own (pitched) axes
    assert centre[1] > 0.01 and centre[2] > -0.2  # pitched up: a move back also rises
    handle = view._frustums[2][0]
    np.testing.assert_allclose(handle.position, centre, atol=1e-6)
    top = (1 + layout.PATH_LIFT) * np.tan(view.initial_view.fov / 2)
    np.testing.assert_allclose(view.path.points[-1, 1], centre + view._frustum_scale * (
        pose.matrix[:3, 2] - top * pose.matrix[:3, 1]), atol=1e-5)
    depth = layout.scene_depth(view.splats("final")[0], np.eye(4))
    assert server.initial_camera.position[2] == pytest.approx(
        centre[2] - layout.SETBACK_FRACTION * depth, rel=1e-5)
    assert view.gui["yaw"].min == 0.0 and view.gui["yaw"].max == 10.0
    assert "step 2: pose ypr" in view.gui["views"].options[2]
  finally:
    server.stop()


# -- experiments/view.py -------------------------------------------------------------------


def _view(*args, pre=""):
  code = (f"{pre}import runpy, sys; sys.argv = ['view.py'] + {list(args)!r}; "
          "runpy.run_path('experiments/view.py', run_name='__main__')")
  return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                        text=True, timeout=120)


def test_view_errors_are_one_line(run_dir, tmp_path):
  _viser_or_skip()
  r = _view(f"--workdir={tmp_path}")
  assert r.returncode == 2 and r.stderr.strip().startswith("error: ")
  assert "cameras.json" in r.stderr and len(r.stderr.strip().splitlines()) == 1
  import socket
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    s.listen()
    busy = s.getsockname()[1]
    r = _view(f"--workdir={run_dir}", f"--port={busy}")
  assert r.returncode == 2 and "busy" in r.stderr, r.stderr
  assert len(r.stderr.strip().splitlines()) == 1
  # Without the extra: viser made unimportable.
  r = _view(f"--workdir={run_dir}", pre="import sys; sys.modules['viser'] = None; ")
  assert r.returncode == 2 and "[viewer] extra" in r.stderr, r.stderr
  assert len(r.stderr.strip().splitlines()) == 1


def test_export_writes_the_client_with_the_recording(run_dir, tmp_path):
  _viser_or_skip()
  out = str(tmp_path / "static")
  r = _view(f"--workdir={run_dir}", f"--export={out}")
  assert r.returncode == 0, r.stderr
  html = open(os.path.join(out, "index.html"), encoding="utf-8").read()
  assert "__VISER_EMBED_DATA__" in html
  data = open(os.path.join(out, "scene.viser"), "rb").read()
  assert len(data) > 1000


# -- in a real browser (headless Chromium) -------------------------------------------------

import browser  # pylint: disable=g-import-not-at-top,wrong-import-position

_CANVAS = (1024, 576)  # CSS px = device px (scale 1): 8x the run's 128x72
_DOCS = os.environ.get("FD_JAX_WRITE_DOCS_IMAGES") == "1"


def _browser_or_skip():
  _viser_or_skip()
  why = browser.missing()
  if why:
    pytest.skip(f"browser tests need {why}")


def _png(data: bytes) -> np.ndarray:
  import io
  from PIL import Image
  return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), np.float32) / 255.0


def _psnr(a, b):
  return float(-10 * np.log10(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def _settled(session, selector, *, timeout_s=90.0):
  """The screenshot of `selector` once two in a row agree (splats sorted, faded in)."""
  import time
  deadline = time.monotonic() + timeout_s
  prev = _png(session.screenshot(selector=selector))
  while True:
    time.sleep(1.0)
    cur = _png(session.screenshot(selector=selector))
    if np.abs(cur - prev).max() <= 2 / 255 or time.monotonic() > deadline:
      return cur
    prev = cur


def _close_notifications(session):
  for button in session.page.locator(".mantine-Notification-closeButton").all():
    button.click()


@pytest.mark.slow
def test_viewer_in_chromium_matches_fd_jax_render(run_dir):
  _browser_or_skip()
  from fd_jax import viewer
  server, view = viewer.serve(run_dir, port=0)
  url = f"http://127.0.0.1:{server.get_port()}/"
  final = splats.load_scene(os.path.join(run_dir, "scene.ply"))
  try:
    with browser.session((1400, _CANVAS[1])) as s:
      s.goto(url)
      s.wait_for("window.__viserMutable && window.__viserMutable.canvas && window"
                 ".__viserMutable.canvas.getBoundingClientRect().width < window.innerWidth")
      # Size the window so that the canvas (beside the docked panel) is exactly _CANVAS.
      rect = s.page.evaluate("(() => { const r = window.__viserMutable.canvas"
                             ".getBoundingClientRect(); return [r.width, r.height]; })()")
      s.page.set_viewport_size({"width": int(1400 - rect[0] + _CANVAS[0]),
                                "height": _CANVAS[1]})
      s.wait_for(f"window.__viserMutable.canvas.width === {_CANVAS[0]} && "
                 f"window.__viserMutable.canvas.height === {_CANVAS[1]}")
      _close_notifications(s)
      view.set_cameras_visible(False)  # as the "show cameras" checkbox does
      psnrs = {}
      for yaw in (0.0, 20.0):
        cam = view.yaw_camera(yaw)
        view.move_all(cam)  # the camera set from Python
        shot = _settled(s, "canvas")
        assert shot.shape == (_CANVAS[1], _CANVAS[0], 3)
        ref = np.asarray(rasterizer.render(final, camera_lib.resize(cam, *_CANVAS),
                                           background=jnp.zeros(3)).rgb)
        psnrs[yaw] = _psnr(shot, np.clip(ref, 0, 1))
        if _DOCS and yaw == 0.0:
          writers.save_png(os.path.join(ROOT, "docs", "images", "viewer_vs_fd_jax.png"),
                          np.concatenate([shot, np.clip(ref, 0, 1)], 1))
      print(f"viewer vs fd_jax.render PSNR: yaw 0 {psnrs[0.0]:.2f} dB, yaw +20 "
            f"{psnrs[20.0]:.2f} dB")
      assert psnrs[0.0] >= 25.0 and psnrs[20.0] >= 25.0, psnrs
      if _DOCS:
        s.page.set_viewport_size({"width": 1400, "height": 700})
        view.set_cameras_visible(True)
        for client in server.get_clients().values():  # the first view a user gets
          view.move_client_to_initial_view(client)
        _settled(s, "canvas")
        s.screenshot(os.path.join(ROOT, "docs", "images", "viewer.png"))
      assert not browser.unexpected(s.errors), s.errors
  finally:
    server.stop()


@pytest.mark.slow
def test_first_view_in_chromium_shows_the_scene(run_dir):
  """A new client's view is the set-back initial view (matching fd_jax.render there),
  and the frustums and path cover a small part of it, not the whole canvas."""
  _browser_or_skip()
  from fd_jax import viewer
  server, view = viewer.serve(run_dir, port=0)
  final = splats.load_scene(os.path.join(run_dir, "scene.ply"))
  try:
    with browser.session((1280, 720)) as s:  # the canvas: 1280 less the docked panel
      s.goto(f"http://127.0.0.1:{server.get_port()}/")
      s.wait_for("window.__viserMutable && window.__viserMutable.canvas")
      _close_notifications(s)
      with_cameras = _settled(s, "canvas")
      view.set_cameras_visible(False)
      without = _settled(s, "canvas")
      h, w = without.shape[:2]
      v = view.initial_view
      z = (v.look_at - v.position) / np.linalg.norm(v.look_at - v.position)
      x = np.cross(z, v.up)
      x /= np.linalg.norm(x)
      rot = np.stack([x, np.cross(z, x), z])
      viewmat = np.eye(4)
      viewmat[:3, :3], viewmat[:3, 3] = rot, -rot @ v.position
      f = 0.5 * h / np.tan(0.5 * v.fov)
      cam = camera_lib.make_camera(fx=f, fy=f, cx=w / 2, cy=h / 2, width=w, height=h,
                                   viewmat=viewmat)
      ref = np.clip(np.asarray(rasterizer.render(final, cam, background=jnp.zeros(3)).rgb),
                    0, 1)
      psnr = _psnr(without, ref)
      changed = float(np.mean(np.abs(with_cameras - without).max(-1) > 8 / 255))
      print(f"first view vs fd_jax.render PSNR {psnr:.2f} dB; cameras and path cover "
            f"{100 * changed:.1f}% of it")
      assert without.std() > 0.05 and psnr >= 25.0, psnr
      assert changed < 0.15, changed
      assert not browser.unexpected(s.errors), s.errors
  finally:
    server.stop()


@pytest.mark.slow
def test_static_export_opens_from_http_server(run_dir, tmp_path):
  _browser_or_skip()
  from fd_jax import viewer
  out = str(tmp_path / "static")
  viewer.export_run(run_dir, out)
  with browser.static_server(out) as url, browser.session((800, 450)) as s:
    s.goto(url)
    s.wait_for("window.__viserMutable && window.__viserMutable.canvas && "
               "Object.keys(window.__viserSceneTree.getState())"
               ".filter(k => k.startsWith('/scene/')).length === 4")
    _close_notifications(s)
    shot = _settled(s, "canvas")
    assert shot.std() > 0.05  # the room, not an empty canvas
    names = set(s.page.evaluate("Object.keys(window.__viserSceneTree.getState())"))
    assert {"/cameras/00", "/cameras/01", "/cameras/02", "/path"} <= names
    assert not browser.unexpected(s.errors), s.errors


def test_view_serves_and_prints_the_url(run_dir):
  _viser_or_skip()
  import urllib.request
  proc = subprocess.Popen([sys.executable, "experiments/view.py", f"--workdir={run_dir}",
                           "--port=0"], cwd=ROOT, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
  try:
    for _ in range(20):  # viser's own banner comes first
      line = proc.stdout.readline()
      if line.startswith("viewer of ") or not line:
        break
    assert line.startswith("viewer of ") and "http://127.0.0.1:" in line, line
    url = line.split()[3]
    with urllib.request.urlopen(url, timeout=30) as r:
      assert r.status == 200 and b"<html" in r.read(2000).lower()
  finally:
    proc.terminate()
    proc.wait(timeout=30)
