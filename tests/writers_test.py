"""Tests for fd_jax.data.writers: atomic writes, PNG / strict JSON / npz / GIF / mp4."""

import json
import os

import cv2
import numpy as np
import pytest
from PIL import Image, ImageSequence

from fd_jax.data import readers
from fd_jax.data import writers

H, W = 20, 30


def _listing(folder):
  return sorted(os.listdir(folder))


# --- atomic writes --------------------------------------------------------------------


def test_atomic_write_success_leaves_only_the_file(tmp_path):
  path = str(tmp_path / "out.txt")
  with writers.atomic_write(path, "w") as f:
    f.write("hello")
    assert not os.path.exists(path)  # Nothing under the final name until success.
  assert _listing(tmp_path) == ["out.txt"]
  assert open(path, encoding="utf-8").read() == "hello"


def test_atomic_write_exception_leaves_no_file_and_no_temp_file(tmp_path):
  path = str(tmp_path / "out.bin")
  with pytest.raises(RuntimeError, match="boom"):
    with writers.atomic_write(path) as f:
      f.write(b"partial")
      raise RuntimeError("boom")
  assert _listing(tmp_path) == []


def test_atomic_write_exception_keeps_the_old_file(tmp_path):
  path = tmp_path / "out.txt"
  path.write_text("old")
  with pytest.raises(KeyboardInterrupt):
    with writers.atomic_write(str(path), "w") as f:
      f.write("new")
      raise KeyboardInterrupt
  assert path.read_text() == "old"
  assert _listing(tmp_path) == ["out.txt"]


def test_save_png_round_trip(tmp_path):
  rgb = np.random.default_rng(5).uniform(size=(H, W, 3)).astype(np.float32)
  path = str(tmp_path / "x.png")
  writers.save_png(path, rgb)
  back = readers.load_image(path)
  np.testing.assert_allclose(back, rgb, atol=0.5 / 255 + 1e-6)
  np.testing.assert_array_equal(np.asarray(Image.open(path)), np.round(rgb * 255).astype(np.uint8))
  writers.save_png(path, np.array([[-1.0, 2.0]]))  # Out-of-range values are clipped.
  np.testing.assert_array_equal(np.asarray(Image.open(path)), [[0, 255]])
  assert _listing(tmp_path) == ["x.png"]


def test_save_png_bool_mask(tmp_path):
  mask = np.zeros((H, W), bool)
  mask[3:7, 10:20] = True
  path = str(tmp_path / "m.png")
  writers.save_png(path, mask)
  img = Image.open(path)
  assert img.mode == "L"
  np.testing.assert_array_equal(np.asarray(img), mask.astype(np.uint8) * 255)


def test_save_json_round_trip(tmp_path):
  obj = {"psnr": {"-30": 17.5, "10": 21.25}, "names": ["a", "b"], "ok": True, "n": None}
  path = str(tmp_path / "m.json")
  writers.save_json(path, obj)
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
  writers.save_json(path, obj)
  got = _strict_loads(open(path, encoding="utf-8").read())
  assert got == {"psnr_hole": None, "best": None, "worst": None, "np": None, "ok": 2.5,
                 "n": 3, "flag": True, "arr": [1.0, None, None], "nested": [{"x": [None, 1]}]}
  assert _strict_loads(writers.dumps_json({"a": float("nan")})) == {"a": None}
  with pytest.raises(ValueError, match="non-standard"):
    _strict_loads('{"a": NaN}')  # the parser the project's tests use is strict


def test_save_npz_round_trip(tmp_path):
  arrays = {"means": np.random.default_rng(6).normal(size=(5, 3)).astype(np.float32),
            "valid": np.array([True, False, True]), "count": 3}
  path = str(tmp_path / "s.npz")
  writers.save_npz(path, **arrays)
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
  writers.save_gif(path, frames, fps=5.0)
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
  writers.save_mp4(path, frames, fps=10.0)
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
    writers.save_mp4(str(tmp_path / "t.mp4"), _flat_frames(2, H, W))
  assert _listing(tmp_path) == []


def test_atomic_writes_get_ordinary_permissions(tmp_path):
  path = str(tmp_path / "x.png")
  writers.save_png(path, np.zeros((4, 4, 3), np.float32))
  mask = os.umask(0)
  os.umask(mask)
  assert os.stat(path).st_mode & 0o777 == 0o666 & ~mask
