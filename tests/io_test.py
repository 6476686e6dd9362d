"""Tests for fd_jax.data.io: image and depth loading, atomic outputs and the staged workdir."""

import json
import os

import cv2
import numpy as np
import pytest
from PIL import Image, ImageSequence

from fd_jax.data import io
from fd_jax.errors import UserError

H, W = 20, 30


def _rgb8(seed=0):
  return np.random.default_rng(seed).integers(0, 256, (H, W, 3), dtype=np.uint8)


def _listing(folder):
  return sorted(os.listdir(folder))


# --- load_image -----------------------------------------------------------------------


def test_load_8_bit_png_is_rgb_in_unit_range(tmp_path):
  rgb = _rgb8()
  path = str(tmp_path / "a.png")
  assert cv2.imwrite(path, rgb[..., ::-1])  # cv2 writes BGR.
  img = io.load_image(path)
  assert img.dtype == np.float32 and img.shape == (H, W, 3) and img.flags.c_contiguous
  np.testing.assert_array_equal(img, rgb.astype(np.float32) / 255.0)


def test_load_16_bit_png(tmp_path):
  rgb = np.random.default_rng(1).integers(0, 65536, (H, W, 3), dtype=np.uint16)
  path = str(tmp_path / "a16.png")
  assert cv2.imwrite(path, rgb[..., ::-1])
  img = io.load_image(path)
  assert img.dtype == np.float32
  np.testing.assert_allclose(img, rgb.astype(np.float64) / 65535.0, rtol=1e-6, atol=1e-7)


def test_load_jpeg(tmp_path):
  # Flat colour blocks survive JPEG almost exactly; the channel order must be RGB.
  rgb = np.zeros((32, 48, 3), np.uint8)
  rgb[:, :16] = (200, 30, 30)
  rgb[:, 16:32] = (30, 200, 30)
  rgb[:, 32:] = (30, 30, 200)
  path = str(tmp_path / "a.jpg")
  Image.fromarray(rgb).save(path, format="JPEG", quality=100)
  img = io.load_image(path)
  assert img.shape == (32, 48, 3)
  for block in (slice(2, 14), slice(18, 30), slice(34, 46)):
    np.testing.assert_allclose(img[4:28, block], rgb[4:28, block] / 255.0, atol=4 / 255)


def test_load_gray_png_is_replicated(tmp_path):
  gray = _rgb8()[..., 0]
  path = str(tmp_path / "g.png")
  Image.fromarray(gray, mode="L").save(path)
  img = io.load_image(path)
  assert img.shape == (H, W, 3)
  for c in range(3):
    np.testing.assert_array_equal(img[..., c], gray / np.float32(255.0))


def test_load_rgba_png_drops_alpha(tmp_path):
  rgba = np.concatenate([_rgb8(2), np.full((H, W, 1), 7, np.uint8)], -1)
  path = str(tmp_path / "rgba.png")
  Image.fromarray(rgba, mode="RGBA").save(path)
  img = io.load_image(path)
  assert img.shape == (H, W, 3)
  np.testing.assert_array_equal(img, rgba[..., :3] / np.float32(255.0))


def test_load_image_errors(tmp_path):
  with pytest.raises(UserError, match="not found"):
    io.load_image(str(tmp_path / "missing.png"))
  with pytest.raises(UserError, match="not found"):
    io.load_image("")
  with pytest.raises(UserError, match="not found"):  # A folder is not an image file.
    io.load_image(str(tmp_path))
  text = tmp_path / "notes.png"
  text.write_text("this is not an image")
  with pytest.raises(UserError, match="cannot read"):
    io.load_image(str(text))


def test_load_float_image_is_rejected(tmp_path):
  path = str(tmp_path / "f.tiff")
  if not cv2.imwrite(path, np.ones((H, W, 3), np.float32)):
    pytest.skip("this OpenCV build cannot write float TIFF")
  with pytest.raises(UserError, match="unsupported image sample type"):
    io.load_image(path)


# --- load_depth -----------------------------------------------------------------------


def test_load_depth_npy(tmp_path):
  depth = np.random.default_rng(3).uniform(0.5, 8.0, (H, W))  # float64 on disk
  path = str(tmp_path / "d.npy")
  np.save(path, depth)
  out = io.load_depth(path, png_scale=0.001)
  assert out.dtype == np.float32 and out.shape == (H, W)
  np.testing.assert_allclose(out, depth, rtol=1e-7)
  np.save(str(tmp_path / "d1.npy"), depth[None, :, :, None])  # Singleton axes squeezed.
  np.testing.assert_allclose(io.load_depth(str(tmp_path / "d1.npy"), png_scale=1.0), depth,
                             rtol=1e-7)


def test_load_depth_16_bit_png_uses_png_scale(tmp_path):
  raw = np.random.default_rng(4).integers(1, 65536, (H, W), dtype=np.uint16)
  path = str(tmp_path / "d.png")
  assert cv2.imwrite(path, raw)
  np.testing.assert_allclose(io.load_depth(path, png_scale=0.001), raw * 0.001, rtol=1e-6)
  np.testing.assert_allclose(io.load_depth(path, png_scale=0.0002), raw * 0.0002, rtol=1e-6)


def test_load_depth_rejects_8_bit_and_colour_png(tmp_path):
  path8 = str(tmp_path / "d8.png")
  assert cv2.imwrite(path8, np.full((H, W), 100, np.uint8))
  with pytest.raises(UserError, match="16-bit"):
    io.load_depth(path8, png_scale=0.001)
  path3 = str(tmp_path / "d3.png")
  assert cv2.imwrite(path3, np.full((H, W, 3), 1000, np.uint16))
  with pytest.raises(UserError, match="single-channel 16-bit"):
    io.load_depth(path3, png_scale=0.001)


@pytest.mark.parametrize("array", [
    np.ones((H, W, 2), np.float32),  # 3-D
    np.ones((W,), np.float32),  # 1-D
    np.ones((H, W), bool),  # not numeric
])
def test_load_depth_rejects_non_2d_numeric_arrays(tmp_path, array):
  path = str(tmp_path / "d.npy")
  np.save(path, array)
  with pytest.raises(UserError, match="2-D numeric"):
    io.load_depth(path, png_scale=0.001)


def test_load_depth_unreadable_npy(tmp_path):
  (tmp_path / "text.npy").write_text("not an array")
  with pytest.raises(UserError, match="cannot read depth"):
    io.load_depth(str(tmp_path / "text.npy"), png_scale=0.001)
  np.save(str(tmp_path / "obj.npy"), np.array([{"a": 1}], dtype=object), allow_pickle=True)
  with pytest.raises(UserError, match="cannot read depth"):
    io.load_depth(str(tmp_path / "obj.npy"), png_scale=0.001)
  with pytest.raises(UserError, match="not found"):
    io.load_depth(str(tmp_path / "missing.npy"), png_scale=0.001)


# --- atomic writes --------------------------------------------------------------------


def test_atomic_write_success_leaves_only_the_file(tmp_path):
  path = str(tmp_path / "out.txt")
  with io.atomic_write(path, "w") as f:
    f.write("hello")
    assert not os.path.exists(path)  # Nothing under the final name until success.
  assert _listing(tmp_path) == ["out.txt"]
  assert open(path, encoding="utf-8").read() == "hello"


def test_atomic_write_exception_leaves_no_file_and_no_temp_file(tmp_path):
  path = str(tmp_path / "out.bin")
  with pytest.raises(RuntimeError, match="boom"):
    with io.atomic_write(path) as f:
      f.write(b"partial")
      raise RuntimeError("boom")
  assert _listing(tmp_path) == []


def test_atomic_write_exception_keeps_the_old_file(tmp_path):
  path = tmp_path / "out.txt"
  path.write_text("old")
  with pytest.raises(KeyboardInterrupt):
    with io.atomic_write(str(path), "w") as f:
      f.write("new")
      raise KeyboardInterrupt
  assert path.read_text() == "old"
  assert _listing(tmp_path) == ["out.txt"]


def test_save_png_round_trip(tmp_path):
  rgb = np.random.default_rng(5).uniform(size=(H, W, 3)).astype(np.float32)
  path = str(tmp_path / "x.png")
  io.save_png(path, rgb)
  back = io.load_image(path)
  np.testing.assert_allclose(back, rgb, atol=0.5 / 255 + 1e-6)
  np.testing.assert_array_equal(np.asarray(Image.open(path)), np.round(rgb * 255).astype(np.uint8))
  io.save_png(path, np.array([[-1.0, 2.0]]))  # Out-of-range values are clipped.
  np.testing.assert_array_equal(np.asarray(Image.open(path)), [[0, 255]])
  assert _listing(tmp_path) == ["x.png"]


def test_save_png_bool_mask(tmp_path):
  mask = np.zeros((H, W), bool)
  mask[3:7, 10:20] = True
  path = str(tmp_path / "m.png")
  io.save_png(path, mask)
  img = Image.open(path)
  assert img.mode == "L"
  np.testing.assert_array_equal(np.asarray(img), mask.astype(np.uint8) * 255)


def test_save_json_round_trip(tmp_path):
  obj = {"psnr": {"-30": 17.5, "10": 21.25}, "names": ["a", "b"], "ok": True, "n": None}
  path = str(tmp_path / "m.json")
  io.save_json(path, obj)
  text = open(path, encoding="utf-8").read()
  assert text.endswith("\n")
  assert json.loads(text) == obj
  assert list(json.loads(text)["psnr"]) == ["-30", "10"]  # Insertion order kept.


def test_save_npz_round_trip(tmp_path):
  arrays = {"means": np.random.default_rng(6).normal(size=(5, 3)).astype(np.float32),
            "valid": np.array([True, False, True]), "count": 3}
  path = str(tmp_path / "s.npz")
  io.save_npz(path, **arrays)
  with np.load(path) as data:
    assert set(data.files) == set(arrays)
    for k, v in arrays.items():
      np.testing.assert_array_equal(data[k], np.asarray(v))
      assert data[k].dtype == np.asarray(v).dtype
  assert _listing(tmp_path) == ["s.npz"]


def _flat_frames(n, h, w):
  colors = [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0)]
  return [np.broadcast_to(np.asarray(colors[i % len(colors)], np.float32), (h, w, 3))
          for i in range(n)]


def test_save_gif(tmp_path):
  frames = _flat_frames(4, H, W)
  path = str(tmp_path / "t.gif")
  io.save_gif(path, frames, fps=5.0)
  with Image.open(path) as gif:
    assert gif.size == (W, H)
    decoded = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(gif)]
    assert gif.info.get("duration") == 200
  assert len(decoded) == 4
  for got, want in zip(decoded, frames):
    np.testing.assert_array_equal(got, (want * 255).astype(np.uint8))
  assert _listing(tmp_path) == ["t.gif"]


def _read_video(path):
  cap = cv2.VideoCapture(path)
  assert cap.isOpened()
  frames = []
  while True:
    ok, frame = cap.read()
    if not ok:
      break
    frames.append(frame[..., ::-1].astype(np.float32) / 255.0)  # BGR -> RGB
  cap.release()
  return frames


@pytest.mark.parametrize("h, w", [(H, W), (25, 33)])  # Odd sizes are padded to even.
def test_save_mp4(tmp_path, h, w):
  frames = _flat_frames(6, h, w)
  path = str(tmp_path / "t.mp4")
  try:
    io.save_mp4(path, frames, fps=10.0)
  except RuntimeError as e:
    assert not os.path.exists(path)
    pytest.skip(f"no mp4v encoder: {e}")
  assert _listing(tmp_path) == ["t.mp4"]
  decoded = _read_video(path)
  assert len(decoded) == 6
  for got, want in zip(decoded, frames):
    assert got.shape == (h + h % 2, w + w % 2, 3)
    # Lossy codec: flat colours come back within a few levels (edge padding included).
    np.testing.assert_allclose(got[2:-2, 2:-2], want[0, 0] + np.zeros_like(got[2:-2, 2:-2]),
                               atol=0.08)
    np.testing.assert_allclose(got[-1, -1], want[0, 0], atol=0.08)


# --- StagedWorkdir --------------------------------------------------------------------


def test_staged_workdir_commit_moves_files_and_keeps_unrelated_ones(tmp_path):
  workdir = tmp_path / "run"
  (workdir / "old").mkdir(parents=True)
  (workdir / "notes.txt").write_text("keep me")
  (workdir / "old" / "x.txt").write_text("keep me too")
  (workdir / "metrics.json").write_text("stale")
  stage = io.StagedWorkdir(str(workdir))
  assert os.path.isdir(stage.path) and os.path.dirname(stage.path) == str(tmp_path)
  io.save_json(stage.file("metrics.json"), {"psnr": 20.0})
  io.save_png(stage.file("views", "+10.png"), np.zeros((2, 2, 3)))
  io.save_png(stage.file("views", "deep", "-10.png"), np.ones((2, 2, 3)))
  assert not (workdir / "views").exists()  # Nothing visible before the commit.
  assert (workdir / "metrics.json").read_text() == "stale"
  stage.commit()
  assert json.loads((workdir / "metrics.json").read_text()) == {"psnr": 20.0}
  assert (workdir / "notes.txt").read_text() == "keep me"
  assert (workdir / "old" / "x.txt").read_text() == "keep me too"
  assert (workdir / "views" / "+10.png").is_file()
  assert (workdir / "views" / "deep" / "-10.png").is_file()
  assert not os.path.exists(stage.path)
  assert _listing(tmp_path) == ["run"]


def test_staged_workdir_commit_creates_a_new_workdir(tmp_path):
  workdir = tmp_path / "a" / "b" / "run"  # Parents are created too.
  stage = io.StagedWorkdir(str(workdir))
  io.save_json(stage.file("m.json"), [1, 2])
  stage.commit()
  assert _listing(workdir) == ["m.json"]
  assert _listing(workdir.parent) == ["run"]


def test_staged_workdir_discard_leaves_nothing(tmp_path):
  stage = io.StagedWorkdir(str(tmp_path / "run"))
  io.save_json(stage.file("sub", "m.json"), {})
  stage.discard()
  assert _listing(tmp_path) == []
  existing = tmp_path / "kept"
  existing.mkdir()
  (existing / "a.txt").write_text("a")
  stage = io.StagedWorkdir(str(existing))
  io.save_json(stage.file("a.txt"), "replaced?")
  stage.discard()
  assert _listing(tmp_path) == ["kept"]
  assert (existing / "a.txt").read_text() == "a"


def test_staged_workdir_errors(tmp_path):
  (tmp_path / "file").write_text("x")
  with pytest.raises(UserError, match="not a folder"):
    io.StagedWorkdir(str(tmp_path / "file"))
  with pytest.raises(UserError, match="cannot create the workdir's parent"):
    io.StagedWorkdir(str(tmp_path / "file" / "sub" / "run"))
  assert _listing(tmp_path) == ["file"]


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root can write into read-only folders")
def test_staged_workdir_unwritable_parent(tmp_path):
  parent = tmp_path / "ro"
  parent.mkdir()
  parent.chmod(0o555)
  try:
    with pytest.raises(UserError, match="not writable"):
      io.StagedWorkdir(str(parent / "run"))
    assert _listing(parent) == []
  finally:
    parent.chmod(0o755)


def test_staged_workdir_unwritable_reported_without_permissions(tmp_path, monkeypatch):
  """The same check, with write access denied by os.access (works as root too)."""
  real_access = os.access
  denied = str(tmp_path / "ro")
  os.makedirs(denied)
  monkeypatch.setattr(io.os, "access",
                      lambda p, mode: False if os.path.abspath(p) == denied and mode & os.W_OK
                      else real_access(p, mode))
  with pytest.raises(UserError, match="not writable"):
    io.StagedWorkdir(os.path.join(denied, "run"))
  with pytest.raises(UserError, match="not writable"):  # An existing, read-only workdir.
    io.StagedWorkdir(denied)
  assert _listing(denied) == [] and _listing(tmp_path) == ["ro"]
