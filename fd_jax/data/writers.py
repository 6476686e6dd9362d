"""Output writers: every file goes to a temporary name beside it and is renamed over
the destination only when complete (`atomic_write`), so an interrupted run leaves
nothing half-written; files get the permissions of a plain `open` (0666 less the umask).

  Images in: float [H, W, 3] or [H, W] in [0, 1] (or bool masks), quantised to 8 bits by
  `to_uint8` (rounded, clipped; NaN -> 0, +inf -> 1): `save_png`, `save_gif` (frames at
  `fps`) and `save_mp4` (H.264 yuv420p through the `imageio-ffmpeg` package, odd sizes
  edge-padded; RuntimeError when it cannot encode). JSON is strict: numpy / JAX values
  become Python values, NaN and infinities null (`json_safe`, `dumps_json`,
  `save_json`). `save_npz`: named arrays, uncompressed.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
import warnings

import numpy as np
from PIL import Image

__all__ = [
    "atomic_write",
    "json_safe",
    "dumps_json",
    "save_png",
    "save_json",
    "save_npz",
    "save_gif",
    "save_mp4",
    "to_uint8",
]


def to_uint8(image: np.ndarray) -> np.ndarray:
  arr = np.nan_to_num(np.asarray(image, np.float32), nan=0.0, posinf=1.0, neginf=0.0)
  return np.clip(np.round(arr * 255.0), 0, 255).astype(np.uint8)


def _umask() -> int:
  mask = os.umask(0)  # the umask can only be read by setting it
  os.umask(mask)
  return mask


_UMASK = _umask()


@contextlib.contextmanager
def atomic_write(path: str, mode: str = "wb"):
  """Yields a temp file next to `path` (its folder created); renames it over `path`
  only on success. The file gets the permissions of a plain `open` (0666 less the
  umask), not mkstemp's private 0600."""
  directory = os.path.dirname(os.path.abspath(path))
  os.makedirs(directory, exist_ok=True)
  fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=os.path.basename(path))
  try:
    os.fchmod(fd, 0o666 & ~_UMASK)
    with os.fdopen(fd, mode) as f:
      yield f
    os.replace(tmp, path)
  except BaseException:
    with contextlib.suppress(FileNotFoundError):
      os.unlink(tmp)
    raise


def json_safe(obj):
  """`obj` with numpy / JAX scalars and arrays as Python values, tuples as lists and
  every NaN or infinity as None, so that strict JSON can hold it."""
  if isinstance(obj, dict):
    return {k if isinstance(k, (str, int, bool)) or k is None else str(k): json_safe(v)
            for k, v in obj.items()}
  if isinstance(obj, (list, tuple)):
    return [json_safe(v) for v in obj]
  if isinstance(obj, (bool, np.bool_)):
    return bool(obj)
  if isinstance(obj, (int, np.integer)):
    return int(obj)
  if isinstance(obj, (float, np.floating)):
    return float(obj) if math.isfinite(obj) else None
  if isinstance(obj, np.ndarray) or hasattr(obj, "__array__"):
    return json_safe(np.asarray(obj).tolist())
  return obj


def dumps_json(obj, **kwargs) -> str:
  """Strict JSON text of `json_safe(obj)` (never NaN or Infinity)."""
  return json.dumps(json_safe(obj), allow_nan=False, **kwargs)


def save_png(path: str, image: np.ndarray, *, compress_level: int = 6) -> None:
  """float [H,W,3] / [H,W] in [0,1], or bool masks, as an 8-bit PNG. `compress_level`
  0-9 (zlib's; 6 is PIL's default): 1 writes a 1200x680 photograph ~3x faster (75 against
  235 ms here) into a file ~12 % larger; the pixels are the same at every level."""
  arr = np.asarray(image)
  arr = (arr.astype(np.uint8) * 255) if arr.dtype == bool else to_uint8(arr)
  with atomic_write(path) as f:
    Image.fromarray(arr).save(f, format="PNG", compress_level=int(compress_level))


def save_json(path: str, obj) -> None:
  """Strict JSON (NaN / infinities written as null), indented, atomically."""
  text = dumps_json(obj, indent=2, sort_keys=False)
  with atomic_write(path, "w") as f:
    f.write(text + "\n")


def save_npz(path: str, **arrays) -> None:
  with atomic_write(path) as f:
    np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()})


def save_gif(path: str, frames, *, fps: float = 8.0) -> None:
  images = [Image.fromarray(to_uint8(f)) for f in frames]
  with atomic_write(path) as f:
    images[0].save(f, format="GIF", save_all=True, append_images=images[1:],
                   duration=int(1000 / fps), loop=0)


def save_mp4(path: str, frames, *, fps: float = 12.0, crf: int = 18) -> None:
  """Frames float [H,W,3] in [0,1] as an H.264 (yuv420p) mp4; odd sizes are edge-padded.

  Encoded by the ffmpeg that the `imageio-ffmpeg` package ships; raises RuntimeError
  when it is not installed or cannot encode (the caller falls back to GIF).
  """
  try:
    import imageio_ffmpeg  # pylint: disable=import-outside-toplevel
  except ImportError:
    raise RuntimeError("no H.264 encoder (pip install imageio-ffmpeg)") from None
  frames = [to_uint8(f) for f in frames]
  h, w = frames[0].shape[:2]
  ph, pw = h + h % 2, w + w % 2
  directory = os.path.dirname(os.path.abspath(path))
  os.makedirs(directory, exist_ok=True)
  fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=".mp4")
  os.close(fd)
  try:
    writer = imageio_ffmpeg.write_frames(
        tmp, (pw, ph), fps=float(fps), codec="libx264", pix_fmt_out="yuv420p",
        macro_block_size=1, quality=None, ffmpeg_log_level="error",
        output_params=["-crf", str(int(crf)), "-movflags", "+faststart"])
    try:
      with warnings.catch_warnings():  # JAX warns on any fork; ffmpeg is exec'd at once
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
        writer.send(None)  # start ffmpeg
      for f in frames:
        writer.send(np.ascontiguousarray(np.pad(f, ((0, ph - h), (0, pw - w), (0, 0)),
                                                mode="edge")))
    finally:
      writer.close()
    os.replace(tmp, path)
  except (OSError, RuntimeError, StopIteration) as e:
    with contextlib.suppress(FileNotFoundError):
      os.unlink(tmp)
    raise RuntimeError(f"H.264 encoding failed: {str(e).splitlines()[0] if str(e) else e!r}") from e
  except BaseException:
    with contextlib.suppress(FileNotFoundError):
      os.unlink(tmp)
    raise
