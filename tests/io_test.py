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


def _jpeg_bytes(tmp_path):
  path = tmp_path / "good.jpg"
  Image.fromarray(np.random.default_rng(7).integers(0, 256, (64, 80, 3), np.uint8)).save(
      path, quality=90)
  return path.read_bytes()


def _png_bytes(tmp_path, dtype=np.uint8):
  path = str(tmp_path / "good.png")
  top = 255 if dtype == np.uint8 else 65535
  assert cv2.imwrite(path, np.random.default_rng(8).integers(0, top, (40, 50, 3)).astype(dtype))
  return open(path, "rb").read()


def _damaged(tmp_path, case):
  if case == "truncated_jpeg":
    data = _jpeg_bytes(tmp_path)
    return data[:len(data) // 2], "jpg"
  if case == "corrupt_jpeg":  # zeroed entropy-coded bytes: libjpeg warns, decodes anyway
    data = bytearray(_jpeg_bytes(tmp_path))
    data[len(data) // 2:len(data) // 2 + 30] = bytes(30)
    return bytes(data), "jpg"
  if case == "truncated_png":
    data = _png_bytes(tmp_path)
    return data[:len(data) // 2], "png"
  if case == "truncated_png16":
    data = _png_bytes(tmp_path, np.uint16)
    return data[:-40], "png"
  if case == "bad_crc_png":
    data = bytearray(_png_bytes(tmp_path))
    data[200] ^= 0xFF
    return bytes(data), "png"
  if case == "empty":
    return b"", "png"
  raise AssertionError(case)


@pytest.mark.parametrize("case", ["truncated_jpeg", "corrupt_jpeg", "truncated_png",
                                  "truncated_png16", "bad_crc_png", "empty"])
def test_load_image_refuses_damaged_files(tmp_path, capfd, case):
  data, ext = _damaged(tmp_path, case)
  path = tmp_path / f"bad.{ext}"
  path.write_bytes(data)
  with pytest.raises(UserError, match="truncated or corrupt|cannot read|empty file") as e:
    io.load_image(str(path))
  assert str(path) in str(e.value) and "\n" not in str(e.value)
  # The decoder's own complaint is in the message, not loose on stderr.
  assert "JPEG" not in capfd.readouterr().err


def test_load_image_intact_files_leave_stderr_alone(tmp_path, capfd):
  path = tmp_path / "ok.jpg"
  path.write_bytes(_jpeg_bytes(tmp_path))
  print("before", file=__import__("sys").stderr)
  assert io.load_image(str(path)).shape == (64, 80, 3)
  assert capfd.readouterr().err == "before\n"  # fd 2 restored after the decode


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


@pytest.mark.parametrize("array, match", [
    (np.ones((H, W, 2), np.float32), r"one 2-D map \[H, W\], got shape \(20, 30, 2\)"),
    (np.ones((W,), np.float32), r"one 2-D map \[H, W\], got shape \(30,\)"),
    (np.ones((H, W), bool), "is boolean"),
    (np.ones((H, W), np.complex64), "is complex"),
    (np.array([["a", "b"]]), "non-numeric type <U1"),
    (np.zeros((H, W), [("a", np.float32)]), "non-numeric type"),
])
def test_load_depth_rejects_what_is_not_a_real_2d_map(tmp_path, array, match):
  path = str(tmp_path / "d.npy")
  np.save(path, array)
  with pytest.raises(UserError, match=match):
    io.load_depth(path, png_scale=0.001)


def test_load_depth_keeps_a_1x1_map_and_squeezes_singletons(tmp_path):
  # A 1x1 map is a size problem (inputs names it against the image), not a shape one.
  np.save(str(tmp_path / "one.npy"), np.full((1, 1), 2.0))
  assert io.load_depth(str(tmp_path / "one.npy"), png_scale=1.0).shape == (1, 1)
  np.save(str(tmp_path / "one3.npy"), np.full((1, 1, 1, 1), 2.0))
  assert io.load_depth(str(tmp_path / "one3.npy"), png_scale=1.0).shape == (1, 1)


def test_load_depth_integer_npy_is_metres(tmp_path):
  path = str(tmp_path / "d.npy")
  np.save(path, np.full((H, W), 3, np.int32))
  np.testing.assert_array_equal(io.load_depth(path, png_scale=0.001), 3.0)


@pytest.mark.parametrize("values, fmt, match", [
    (np.full((H, W), 3000, np.uint16), "npy", "median of 3000 m.*looks like millimetres; convert"),
    (np.full((H, W), 3000.0), "npy", "looks like millimetres"),
    (np.full((H, W), 3000, np.uint16), "png1", "looks like millimetres; set input.depth_png_scale"),
    (np.full((H, W), 0.002), "npy", "below 0.01 m.*normalised or inverse depth"),
])
def test_load_depth_implausible_for_a_room(tmp_path, values, fmt, match):
  if fmt == "npy":
    path = str(tmp_path / "d.npy")
    np.save(path, values)
  else:
    path = str(tmp_path / "d.png")
    assert cv2.imwrite(path, values)
  with pytest.raises(UserError, match=match):
    io.load_depth(path, png_scale=1.0 if fmt == "png1" else 0.001)


def test_load_depth_bad_png_scale(tmp_path):
  path = str(tmp_path / "d.png")
  assert cv2.imwrite(path, np.full((H, W), 2000, np.uint16))
  for scale in (0.0, -1.0, float("nan")):
    with pytest.raises(UserError, match="depth_png_scale"):
      io.load_depth(path, png_scale=scale)


def test_load_depth_unreadable_npy(tmp_path):
  (tmp_path / "text.npy").write_text("not an array")
  with pytest.raises(UserError, match=r"text.npy is not a NumPy .npy file \(no .npy header\)"):
    io.load_depth(str(tmp_path / "text.npy"), png_scale=0.001)
  np.save(str(tmp_path / "obj.npy"), np.array([{"a": 1}], dtype=object), allow_pickle=True)
  with pytest.raises(UserError, match="holds Python objects, not numbers"):
    io.load_depth(str(tmp_path / "obj.npy"), png_scale=0.001)
  good = tmp_path / "good.npy"
  np.save(str(good), np.full((H, W), 2.0))
  (tmp_path / "cut.npy").write_bytes(good.read_bytes()[:200])
  with pytest.raises(UserError, match="damaged .npy"):
    io.load_depth(str(tmp_path / "cut.npy"), png_scale=0.001)
  (tmp_path / "empty.npy").write_bytes(b"")
  with pytest.raises(UserError, match="empty file"):
    io.load_depth(str(tmp_path / "empty.npy"), png_scale=0.001)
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


def _strict_loads(text):
  def refuse(name):
    raise ValueError(f"non-standard JSON constant {name}")
  return json.loads(text, parse_constant=refuse)


def test_save_json_writes_non_finite_numbers_as_null(tmp_path):
  obj = {"psnr_hole": float("nan"), "best": float("inf"), "worst": -np.inf,
         "np": np.float32(np.nan), "ok": np.float64(2.5), "n": np.int64(3), "flag": np.bool_(True),
         "arr": np.array([1.0, np.nan, np.inf]), "nested": [{"x": (float("nan"), 1)}]}
  path = str(tmp_path / "m.json")
  io.save_json(path, obj)
  got = _strict_loads(open(path, encoding="utf-8").read())
  assert got == {"psnr_hole": None, "best": None, "worst": None, "np": None, "ok": 2.5,
                 "n": 3, "flag": True, "arr": [1.0, None, None], "nested": [{"x": [None, 1]}]}
  assert _strict_loads(io.dumps_json({"a": float("nan")})) == {"a": None}
  with pytest.raises(ValueError, match="non-standard"):
    _strict_loads('{"a": NaN}')  # the parser the project's tests use is strict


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
def test_save_mp4_is_h264(tmp_path, h, w):
  imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
  frames = _flat_frames(6, h, w)
  path = str(tmp_path / "t.mp4")
  io.save_mp4(path, frames, fps=10.0)
  assert _listing(tmp_path) == ["t.mp4"]
  reader = imageio_ffmpeg.read_frames(path)
  meta = next(reader)
  reader.close()
  assert meta["codec"].startswith("h264"), meta
  assert tuple(meta["size"]) == (w + w % 2, h + h % 2) and meta["fps"] == pytest.approx(10.0)
  decoded = _read_video(path)
  assert len(decoded) == 6
  for got, want in zip(decoded, frames):
    assert got.shape == (h + h % 2, w + w % 2, 3)
    # Lossy codec: flat colours come back within a few levels (edge padding included).
    np.testing.assert_allclose(got[2:-2, 2:-2], want[0, 0] + np.zeros_like(got[2:-2, 2:-2]),
                               atol=0.08)
    np.testing.assert_allclose(got[-1, -1], want[0, 0], atol=0.08)


def test_save_mp4_without_the_encoder_raises_runtime_error(tmp_path, monkeypatch):
  import sys  # pylint: disable=g-import-not-at-top
  monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # as if not installed
  with pytest.raises(RuntimeError, match="imageio-ffmpeg"):
    io.save_mp4(str(tmp_path / "t.mp4"), _flat_frames(2, H, W))
  assert _listing(tmp_path) == []


def test_atomic_writes_get_ordinary_permissions(tmp_path):
  path = str(tmp_path / "x.png")
  io.save_png(path, np.zeros((4, 4, 3), np.float32))
  mask = os.umask(0)
  os.umask(mask)
  assert os.stat(path).st_mode & 0o777 == 0o666 & ~mask
