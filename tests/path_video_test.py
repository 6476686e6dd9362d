"""The run's camera path: interpolation (against scipy), the path video, transforms.json."""

import json
import os
import types

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from configs import default
from fd_jax.completion import path_video
from fd_jax.completion import schedule as schedule_lib
from fd_jax.data import trajectory
from fd_jax.errors import UserError
from fd_jax.splatting import camera as camera_lib


def _random_c2w(rng) -> np.ndarray:
  m = np.eye(4)
  m[:3, :3] = Rotation.random(random_state=rng).as_matrix()
  m[:3, 3] = rng.normal(size=3)
  return m


def _cam0(viewmat=None):
  # 64x36: the size other small-camera tests use; a non-centred principal point.
  return camera_lib.make_camera(fx=50.0, fy=52.0, cx=31.0, cy=18.5, width=64, height=36,
                                viewmat=viewmat)


POSES = [schedule_lib.Pose.yaw(10.0), schedule_lib.Pose.yaw(-10.0),
         schedule_lib.Pose.pitch(8.0).translated((0.1, 0.0, -0.2)),
         schedule_lib.Pose.yaw(0.0).backward(0.3)]


def test_quaternion_conversions_match_scipy_and_invert():
  rng = np.random.default_rng(0)
  rots = Rotation.random(50, random_state=rng)
  # Near-pi rotations exercise Shepperd's non-trace branches.
  rots = Rotation.concatenate([rots, Rotation.from_rotvec(
      np.pi * np.eye(3) * 0.999999), Rotation.identity()])
  for rot in rots:
    q = path_video.rotmat_to_quat(rot.as_matrix())
    x, y, z, w = rot.as_quat()  # scipy: scalar last
    ref = np.array([w, x, y, z]) * (1.0 if w >= 0 else -1.0)
    np.testing.assert_allclose(q, ref, atol=1e-9)
    np.testing.assert_allclose(path_video.quat_to_rotmat(q), rot.as_matrix(), atol=1e-12)


def test_slerp_matches_scipy_and_stays_rigid():
  rng = np.random.default_rng(1)
  for _ in range(20):
    a, b = _random_c2w(rng), _random_c2w(rng)
    ts = np.array([0.1, 0.25, 0.5, 0.9])
    ref = Slerp([0.0, 1.0], Rotation.from_matrix([a[:3, :3], b[:3, :3]]))(ts).as_matrix()
    for t, r_ref in zip(ts, ref):
      m = path_video.interpolate_c2w(a, b, float(t))
      np.testing.assert_allclose(m[:3, :3], r_ref, atol=1e-9)
      np.testing.assert_allclose(m[:3, 3], (1 - t) * a[:3, 3] + t * b[:3, 3], atol=1e-12)
      np.testing.assert_allclose(m[:3, :3].T @ m[:3, :3], np.eye(3), atol=1e-12)
      assert np.linalg.det(m[:3, :3]) == pytest.approx(1.0, abs=1e-12)
      np.testing.assert_array_equal(m[3], [0, 0, 0, 1])


def test_slerp_takes_the_short_arc_and_handles_equal_rotations():
  q = path_video.rotmat_to_quat(Rotation.from_euler("y", 170, degrees=True).as_matrix())
  r = path_video.rotmat_to_quat(Rotation.from_euler("y", -170, degrees=True).as_matrix())
  mid = path_video.quat_to_rotmat(path_video.slerp(q, r, 0.5))
  np.testing.assert_allclose(mid, Rotation.from_euler("y", 180, degrees=True).as_matrix(),
                             atol=1e-9)  # through 180, not through 0
  np.testing.assert_allclose(path_video.slerp(q, q, 0.3), q, atol=1e-15)
  np.testing.assert_allclose(path_video.slerp(q, -q, 0.7), q, atol=1e-15)


def test_yaw_interpolates_to_the_intermediate_yaw():
  """Independent of quaternions: a quarter of the way from yaw 0 to yaw 20 is yaw 5."""
  a = schedule_lib.Pose.yaw(0.0).matrix
  b = schedule_lib.Pose.yaw(20.0).matrix
  np.testing.assert_allclose(path_video.interpolate_c2w(a, b, 0.25)[:3, :3],
                             np.asarray(schedule_lib.Pose.yaw(5.0).rotation), atol=1e-7)


def test_interpolate_path_passes_through_every_camera_exactly():
  rng = np.random.default_rng(2)
  c2ws = [_random_c2w(rng) for _ in range(4)]
  out = path_video.interpolate_path(c2ws, 5)
  assert len(out) == 5 * 3 + 1
  for k, m in enumerate(c2ws):
    np.testing.assert_array_equal(out[5 * k], m)  # bit for bit, not a round trip
  # Centres move in equal steps of 1/5 of each segment, with no jump at a boundary.
  for i, (a, b) in enumerate(zip(out[:-1], out[1:])):
    seg = c2ws[i // 5 + 1][:3, 3] - c2ws[i // 5][:3, 3]
    np.testing.assert_allclose(b[:3, 3] - a[:3, 3], seg / 5, atol=1e-12)
  single = path_video.interpolate_path(c2ws[:1], 5)
  assert len(single) == 1 and np.array_equal(single[0], c2ws[0])
  with pytest.raises(ValueError, match="frames_per_segment"):
    path_video.interpolate_path(c2ws, 0)


def _stage(root):
  def file(*parts):
    p = os.path.join(root, *parts)
    os.makedirs(os.path.dirname(p), exist_ok=True)
    return p
  return types.SimpleNamespace(file=file)


class _RecordingRenderer:
  """A fake renderer: the image's colour encodes the camera (its yaw), cameras kept."""

  def __init__(self):
    self.cameras = []

  def __call__(self, scene, cam):
    self.cameras.append(cam)
    r = np.asarray(cam.viewmat, np.float64)[:3, :3].T
    yaw = np.degrees(np.arctan2(r[0, 2], r[2, 2]))
    img = np.zeros((cam.height, cam.width, 3), np.float32)
    img[..., 0] = 0.5 + yaw / 60.0
    img[..., 1] = np.linspace(0, 1, cam.width)[None]
    return types.SimpleNamespace(rgb=img)


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # ffmpeg is exec'd at once
def test_path_video_is_h264_with_the_expected_frames(tmp_path):
  imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
  c = default.get_config()
  c.output.path_video = "on"  # the yaw schedule (auto writes it for camera paths only)
  c.output.path_video_frames_per_segment = 3
  cam0 = _cam0()
  renderer, notes = _RecordingRenderer(), []
  name = path_video.write_path_video(_stage(str(tmp_path)), c, POSES, renderer, None, cam0,
                                     notes.append)
  assert name == "path.mp4" and not notes
  expected = 3 * len(POSES) + 1
  assert len(renderer.cameras) == expected
  # The path's own cameras at every third frame, exactly those the loop used.
  for k, cam in enumerate(path_video.path_cameras(cam0, POSES)):
    np.testing.assert_array_equal(np.asarray(renderer.cameras[3 * k].viewmat),
                                  np.asarray(cam.viewmat))
  reader = imageio_ffmpeg.read_frames(str(tmp_path / "path.mp4"))
  meta = next(reader)
  frames = list(reader)
  assert meta["codec"] == "h264" and tuple(meta["size"]) == (64, 36)
  assert len(frames) == expected
  # The yaw sweep shows: frame 3 (yaw +10) is redder than frame 6 (yaw -10).
  red = [np.frombuffer(f, np.uint8).reshape(36, 64, 3)[..., 0].mean() for f in frames]
  assert red[3] > red[0] > red[6]


def test_path_video_off_or_gif(tmp_path):
  c = default.get_config()
  c.output.path_video = "off"
  assert path_video.write_path_video(_stage(str(tmp_path)), c, POSES, _RecordingRenderer(),
                                     None, _cam0(), print) is None
  c.output.path_video = "on"
  c.output.turntable_format = "gif"
  c.output.path_video_frames_per_segment = 1
  assert path_video.write_path_video(_stage(str(tmp_path)), c, POSES[:2],
                                     _RecordingRenderer(), None, _cam0(), print) == "path.gif"
  from PIL import Image
  with Image.open(tmp_path / "path.gif") as im:
    assert im.n_frames == 3
  assert not os.path.exists(tmp_path / "path.mp4")


def test_auto_writes_a_video_for_a_camera_path_not_for_the_yaw_schedule():
  c = default.get_config()
  assert c.output.path_video == "auto"
  yaws = [schedule_lib.Pose.yaw(a) for a in (10.0, -10.0)]
  assert not path_video.wanted(c.output, yaws)  # the turntable shows the yaw sweep
  assert path_video.wanted(c.output, yaws + [schedule_lib.Pose.yaw(0.0).backward(0.2)])
  assert path_video.wanted(c.output, [schedule_lib.Pose.pitch(5.0)])
  c.output.path_video = "on"
  assert path_video.wanted(c.output, yaws)
  c.output.path_video = "off"
  assert not path_video.wanted(c.output, [schedule_lib.Pose.pitch(5.0)])


def test_check_config_names_the_field():
  c = default.get_config()
  path_video.check_config(c.output)
  c.output.path_video = "yes"
  with pytest.raises(UserError, match="output.path_video 'yes' is unknown; use auto"):
    path_video.check_config(c.output)
  c.output.path_video = "auto"
  c.output.path_video_frames_per_segment = 0
  with pytest.raises(UserError, match="path_video_frames_per_segment must be a whole number"):
    path_video.check_config(c.output)


def _cameras_record(cam0, poses):
  """cameras.json's dict as completion/outputs.py writes it (viewmats rounded to 1e-9)."""
  entry = lambda cam: np.asarray(cam.viewmat, np.float64).round(9).tolist()
  frames = [{"index": 0, "tag": "input", "yaw_deg": 0.0, "backward_m": 0.0,
             "viewmat": entry(cam0), "image": "input.png"}]
  for i, p in enumerate(poses, start=1):
    frames.append({"index": i, "tag": p.file_tag, "yaw_deg": p.yaw_deg,
                   "backward_m": p.backward_m, "viewmat": entry(p.camera(cam0)),
                   "inpainted": f"steps/{i:02d}_{p.file_tag}_inpainted.png"})
  return {"width": cam0.width, "height": cam0.height,
          "K": np.asarray(cam0.K, np.float64).round(9).tolist(), "caption": "",
          "frames": frames}


@pytest.mark.parametrize("world", ["i0", "moved"])
def test_transforms_round_trips_to_the_run_cameras(tmp_path, world):
  viewmat = None if world == "i0" else np.linalg.inv(_random_c2w(np.random.default_rng(3)))
  cam0 = _cam0(viewmat)
  record = json.loads(json.dumps(_cameras_record(cam0, POSES)))  # as read from disk
  path = str(tmp_path / "transforms.json")
  path_video.write_transforms(path, record)
  back = trajectory.read_transforms(path)
  assert len(back) == len(POSES) + 1
  k = np.asarray(record["K"])
  for rec, frame in zip(back, record["frames"]):
    # The run's viewmats are float32 products (orthonormal to ~1e-7), so inverting them
    # as rigid transforms, there and back, is exact to that precision, not to float64's.
    np.testing.assert_allclose(rec.viewmat, frame["viewmat"], atol=1e-6)
    np.testing.assert_allclose(rec.viewmat[:3, :3], np.asarray(frame["viewmat"])[:3, :3],
                               atol=1e-15)
    assert (rec.fx, rec.fy, rec.cx, rec.cy) == (k[0, 0], k[1, 1], k[0, 2], k[1, 2])
    assert (rec.width, rec.height) == (64, 36)
  data = json.load(open(path, encoding="utf-8"))
  assert [f["file_path"] for f in data["frames"]] == (
      ["input.png"] + [f["inpainted"] for f in record["frames"][1:]])
  # OpenGL axes in the file: I0's transform_matrix is diag(1, -1, -1) when it is the world.
  if world == "i0":
    np.testing.assert_allclose(np.asarray(data["frames"][0]["transform_matrix"]),
                               np.diag([1.0, -1.0, -1.0, 1.0]), atol=1e-12)


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")
def test_path_video_of_a_real_render(tmp_path):
  """With the pipeline's Renderer: the video's frame at pose +10 is that pose's render."""
  imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
  from fd_jax.completion.renderer import Renderer
  from fd_jax.splatting import gaussians as gs
  rng = np.random.default_rng(4)
  n = 200
  means = np.stack([rng.uniform(-2, 2, n), rng.uniform(-1, 1, n), rng.uniform(3, 5, n)], -1)
  scene = gs.make_scene(means=means, colors=rng.uniform(0, 1, (n, 3)),
                        scales=np.full((n, 3), 0.15), opacities=np.full(n, 0.9))
  c = default.get_config("smoke")
  c.output.path_video = "on"
  renderer, cam0 = Renderer(c), _cam0()
  poses = POSES[:2]  # +10, -10
  assert path_video.write_path_video(_stage(str(tmp_path)), c, poses, renderer, scene, cam0,
                                     print) == "path.mp4"
  reader = imageio_ffmpeg.read_frames(str(tmp_path / "path.mp4"))
  next(reader)
  frames = [np.frombuffer(f, np.uint8).reshape(36, 64, 3) / 255.0 for f in reader]
  n_seg = c.output.path_video_frames_per_segment
  assert len(frames) == 2 * n_seg + 1
  ref = np.clip(renderer(scene, poses[0].camera(cam0)).rgb, 0, 1)
  psnr = -10 * np.log10(np.mean((frames[n_seg] - ref) ** 2))
  assert psnr > 25.0, psnr  # H.264 (CRF 18, yuv420p: chroma at half size) of a 64x36 view
  other = np.clip(renderer(scene, poses[1].camera(cam0)).rgb, 0, 1)
  other_psnr = -10 * np.log10(np.mean((frames[n_seg] - other) ** 2))
  assert other_psnr < psnr - 5, (psnr, other_psnr)  # and not the other pose's render
