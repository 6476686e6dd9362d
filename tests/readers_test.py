"""Tests for fd_jax.data.readers: image and depth loading, damaged and implausible files."""

import cv2
import numpy as np
import pytest
from PIL import Image

from fd_jax.data import readers
from fd_jax.errors import UserError

H, W = 20, 30


def _rgb8(seed=0):
  return np.random.default_rng(seed).integers(0, 256, (H, W, 3), dtype=np.uint8)


# --- load_image -----------------------------------------------------------------------


def test_load_8_bit_png_is_rgb_in_unit_range(tmp_path):
  rgb = _rgb8()
  path = str(tmp_path / "a.png")
  assert cv2.imwrite(path, rgb[..., ::-1])  # cv2 writes BGR.
  img = readers.load_image(path)
  assert img.dtype == np.float32 and img.shape == (H, W, 3) and img.flags.c_contiguous
  np.testing.assert_array_equal(img, rgb.astype(np.float32) / 255.0)


def test_load_16_bit_png(tmp_path):
  rgb = np.random.default_rng(1).integers(0, 65536, (H, W, 3), dtype=np.uint16)
  path = str(tmp_path / "a16.png")
  assert cv2.imwrite(path, rgb[..., ::-1])
  img = readers.load_image(path)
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
  img = readers.load_image(path)
  assert img.shape == (32, 48, 3)
  for block in (slice(2, 14), slice(18, 30), slice(34, 46)):
    np.testing.assert_allclose(img[4:28, block], rgb[4:28, block] / 255.0, atol=4 / 255)


def test_load_gray_png_is_replicated(tmp_path):
  gray = _rgb8()[..., 0]
  path = str(tmp_path / "g.png")
  Image.fromarray(gray, mode="L").save(path)
  img = readers.load_image(path)
  assert img.shape == (H, W, 3)
  for c in range(3):
    np.testing.assert_array_equal(img[..., c], gray / np.float32(255.0))


def test_load_rgba_png_drops_alpha(tmp_path):
  rgba = np.concatenate([_rgb8(2), np.full((H, W, 1), 7, np.uint8)], -1)
  path = str(tmp_path / "rgba.png")
  Image.fromarray(rgba, mode="RGBA").save(path)
  img = readers.load_image(path)
  assert img.shape == (H, W, 3)
  np.testing.assert_array_equal(img, rgba[..., :3] / np.float32(255.0))


def test_load_image_errors(tmp_path):
  with pytest.raises(UserError, match="not found"):
    readers.load_image(str(tmp_path / "missing.png"))
  with pytest.raises(UserError, match="not found"):
    readers.load_image("")
  with pytest.raises(UserError, match="not found"):  # A folder is not an image file.
    readers.load_image(str(tmp_path))
  text = tmp_path / "notes.png"
  text.write_text("this is not an image")
  with pytest.raises(UserError, match="cannot read"):
    readers.load_image(str(text))


def test_load_float_image_is_rejected(tmp_path):
  path = str(tmp_path / "f.tiff")
  if not cv2.imwrite(path, np.ones((H, W, 3), np.float32)):
    pytest.skip("this OpenCV build cannot write float TIFF")
  with pytest.raises(UserError, match="unsupported image sample type"):
    readers.load_image(path)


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
    readers.load_image(str(path))
  assert str(path) in str(e.value) and "\n" not in str(e.value)
  # The decoder's own complaint is in the message, not loose on stderr.
  assert "JPEG" not in capfd.readouterr().err


def test_load_image_intact_files_leave_stderr_alone(tmp_path, capfd):
  path = tmp_path / "ok.jpg"
  path.write_bytes(_jpeg_bytes(tmp_path))
  print("before", file=__import__("sys").stderr)
  assert readers.load_image(str(path)).shape == (64, 80, 3)
  assert capfd.readouterr().err == "before\n"  # fd 2 restored after the decode


# --- load_depth -----------------------------------------------------------------------


def test_load_depth_npy(tmp_path):
  depth = np.random.default_rng(3).uniform(0.5, 8.0, (H, W))  # float64 on disk
  path = str(tmp_path / "d.npy")
  np.save(path, depth)
  out = readers.load_depth(path, png_scale=0.001)
  assert out.dtype == np.float32 and out.shape == (H, W)
  np.testing.assert_allclose(out, depth, rtol=1e-7)
  np.save(str(tmp_path / "d1.npy"), depth[None, :, :, None])  # Singleton axes squeezed.
  np.testing.assert_allclose(readers.load_depth(str(tmp_path / "d1.npy"), png_scale=1.0), depth,
                             rtol=1e-7)


def test_load_depth_16_bit_png_uses_png_scale(tmp_path):
  raw = np.random.default_rng(4).integers(1, 65536, (H, W), dtype=np.uint16)
  path = str(tmp_path / "d.png")
  assert cv2.imwrite(path, raw)
  np.testing.assert_allclose(readers.load_depth(path, png_scale=0.001), raw * 0.001, rtol=1e-6)
  np.testing.assert_allclose(readers.load_depth(path, png_scale=0.0002), raw * 0.0002, rtol=1e-6)


def test_load_depth_rejects_8_bit_and_colour_png(tmp_path):
  path8 = str(tmp_path / "d8.png")
  assert cv2.imwrite(path8, np.full((H, W), 100, np.uint8))
  with pytest.raises(UserError, match="16-bit"):
    readers.load_depth(path8, png_scale=0.001)
  path3 = str(tmp_path / "d3.png")
  assert cv2.imwrite(path3, np.full((H, W, 3), 1000, np.uint16))
  with pytest.raises(UserError, match="single-channel 16-bit"):
    readers.load_depth(path3, png_scale=0.001)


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
    readers.load_depth(path, png_scale=0.001)


def test_load_depth_keeps_a_1x1_map_and_squeezes_singletons(tmp_path):
  # A 1x1 map is a size problem (inputs names it against the image), not a shape one.
  np.save(str(tmp_path / "one.npy"), np.full((1, 1), 2.0))
  assert readers.load_depth(str(tmp_path / "one.npy"), png_scale=1.0).shape == (1, 1)
  np.save(str(tmp_path / "one3.npy"), np.full((1, 1, 1, 1), 2.0))
  assert readers.load_depth(str(tmp_path / "one3.npy"), png_scale=1.0).shape == (1, 1)


def test_load_depth_integer_npy_is_metres(tmp_path):
  path = str(tmp_path / "d.npy")
  np.save(path, np.full((H, W), 3, np.int32))
  np.testing.assert_array_equal(readers.load_depth(path, png_scale=0.001), 3.0)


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
    readers.load_depth(path, png_scale=1.0 if fmt == "png1" else 0.001)


def test_load_depth_bad_png_scale(tmp_path):
  path = str(tmp_path / "d.png")
  assert cv2.imwrite(path, np.full((H, W), 2000, np.uint16))
  for scale in (0.0, -1.0, float("nan")):
    with pytest.raises(UserError, match="depth_png_scale"):
      readers.load_depth(path, png_scale=scale)


def test_load_depth_unreadable_npy(tmp_path):
  (tmp_path / "text.npy").write_text("not an array")
  with pytest.raises(UserError, match=r"text.npy is not a NumPy .npy file \(no .npy header\)"):
    readers.load_depth(str(tmp_path / "text.npy"), png_scale=0.001)
  np.save(str(tmp_path / "obj.npy"), np.array([{"a": 1}], dtype=object), allow_pickle=True)
  with pytest.raises(UserError, match="holds Python objects, not numbers"):
    readers.load_depth(str(tmp_path / "obj.npy"), png_scale=0.001)
  good = tmp_path / "good.npy"
  np.save(str(good), np.full((H, W), 2.0))
  (tmp_path / "cut.npy").write_bytes(good.read_bytes()[:200])
  with pytest.raises(UserError, match="damaged .npy"):
    readers.load_depth(str(tmp_path / "cut.npy"), png_scale=0.001)
  (tmp_path / "empty.npy").write_bytes(b"")
  with pytest.raises(UserError, match="empty file"):
    readers.load_depth(str(tmp_path / "empty.npy"), png_scale=0.001)
  with pytest.raises(UserError, match="not found"):
    readers.load_depth(str(tmp_path / "missing.npy"), png_scale=0.001)
