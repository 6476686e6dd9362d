"""Input readers: RGB images and metric depth maps, checked as they are read.

  Images are returned as float32 [H, W, 3] in [0, 1] (8- and 16-bit PNG/JPEG; gray and
  RGBA are converted with a logged note); a truncated or corrupt file is a UserError
  naming it, not a decoder warning. Depth is float32 [H, W] camera z in metres: `.npy`
  in metres, or a 16-bit PNG in units of `png_scale` metres (0.001 = mm); values must be
  plausible for a room (median between `DEPTH_MEDIAN_MIN_M` and `DEPTH_MEDIAN_MAX_M`).
"""

from __future__ import annotations

import contextlib
import io as pyio
import logging
import math
import os
import sys
import tempfile

import cv2
import numpy as np
from PIL import Image

from fd_jax.errors import UserError

__all__ = ["load_image", "load_depth", "DEPTH_MEDIAN_MIN_M", "DEPTH_MEDIAN_MAX_M"]

# Median depth outside this range is not metres in a room: millimetres (x1000) or a
# normalised / inverse depth (values around 1e-3) are the usual slips.
DEPTH_MEDIAN_MIN_M = 0.01
DEPTH_MEDIAN_MAX_M = 100.0

# Decoder messages (libjpeg, libpng) that mean the pixels are not what the file claims.
_CORRUPTION_MARKERS = ("premature end", "corrupt", "libpng error", "invalid", "bogus",
                       "truncat", "incorrect data check", "crc error", "bad huffman")


def _read_bytes(path: str, what: str) -> bytes:
  try:
    with open(path, "rb") as f:
      data = f.read()
  except OSError as e:
    raise UserError(f"cannot read {what} {path}: {e.strerror}") from None
  if not data:
    raise UserError(f"{what} {path} is an empty file")
  return data


@contextlib.contextmanager
def _capture_stderr_fd():
  """Collects what C libraries (libjpeg, libpng) print on fd 2 meanwhile; yields a list
  that holds the text after the block."""
  out = []
  try:
    saved = os.dup(2)
  except OSError:  # no fd 2: nothing to capture
    yield out
    return
  sys.stderr.flush()
  with tempfile.TemporaryFile() as tmp:
    os.dup2(tmp.fileno(), 2)
    try:
      yield out
    finally:
      os.dup2(saved, 2)
      os.close(saved)
      tmp.seek(0)
      out.append(tmp.read().decode("utf-8", "replace"))


def _decode(path: str, data: bytes, what: str) -> np.ndarray:
  """cv2-decoded pixels of `data`; decoder complaints about the data are UserErrors."""
  with _capture_stderr_fd() as messages:
    raw = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
  text = " ".join(" ".join(messages).split())
  if raw is None:
    why = f" ({text})" if text else ""
    fmt = _identify(data)
    if fmt:
      raise UserError(f"{what} {path} is truncated or corrupt {fmt} data{why}; re-export or "
                      "re-download it")
    raise UserError(f"cannot read {what} {path}: not a PNG or JPEG image{why}")
  if any(m in text.lower() for m in _CORRUPTION_MARKERS):
    raise UserError(f"{what} {path} is truncated or corrupt ({text}); re-export or re-download it")
  if text:
    logging.info("decoder notes on %s: %s", path, text)
  return raw


def _identify(data: bytes) -> str | None:
  """The image format PIL recognises in `data`'s header (e.g. "JPEG"), or None."""
  try:
    with Image.open(pyio.BytesIO(data)) as im:
      return im.format
  except Exception:  # pylint: disable=broad-except
    return None


def load_image(path: str) -> np.ndarray:
  """Reads an RGB image as float32 [H, W, 3] in [0, 1]; damaged files are UserErrors."""
  if not path or not os.path.isfile(path):
    raise UserError(f"input image not found: {path!r}; pass --config.input.image=FILE")
  raw = _decode(path, _read_bytes(path, "image"), "image")
  if raw.dtype == np.uint16:
    img = raw.astype(np.float32) / 65535.0
  elif raw.dtype == np.uint8:
    img = raw.astype(np.float32) / 255.0
  else:
    raise UserError(f"{path}: unsupported image sample type {raw.dtype}; use 8 or 16 bit")
  if img.ndim == 2:
    logging.info("%s is grayscale; replicating it to RGB", path)
    return np.repeat(img[..., None], 3, -1)
  if img.ndim != 3 or img.shape[2] not in (3, 4):
    raise UserError(f"{path}: {img.shape[2] if img.ndim == 3 else img.ndim} channels; "
                    "expected gray, RGB or RGBA")
  if img.shape[2] == 4:
    logging.info("%s has an alpha channel; it is dropped", path)
    img = img[..., :3]
  return np.ascontiguousarray(img[..., ::-1])  # BGR -> RGB


def _load_npy(path: str) -> np.ndarray:
  data = _read_bytes(path, "depth")
  if not data.startswith(b"\x93NUMPY"):
    raise UserError(f"depth {path} is not a NumPy .npy file (no .npy header); save it "
                    "with numpy.save, or use a 16-bit PNG")
  try:
    with open(path, "rb") as f:
      return np.load(f, allow_pickle=False)
  except ValueError as e:
    if "pickle" in str(e).lower():
      raise UserError(f"depth {path} holds Python objects, not numbers; save a float "
                      "array of metres") from None
    raise UserError(f"depth {path} is a damaged .npy file: {str(e).splitlines()[0]}") from None
  except Exception as e:  # pylint: disable=broad-except  # a damaged header: SyntaxError, ...
    first = str(e).splitlines()[0] if str(e) else type(e).__name__
    raise UserError(f"depth {path} is a damaged .npy file: {first}") from None


def _check_depth_values(path: str, depth: np.ndarray, *, png: bool) -> None:
  good = depth[np.isfinite(depth) & (depth > 0)]
  if good.size == 0:
    return  # validate_depth names the NaN / zero / negative values
  median = float(np.median(good))
  fix = ("set input.depth_png_scale (metres per unit)" if png
         else "convert it to metres")
  if median > DEPTH_MEDIAN_MAX_M:
    raise UserError(f"depth {path} has a median of {median:.4g} m, implausible for a room "
                    f"(above {DEPTH_MEDIAN_MAX_M:g} m): looks like millimetres; {fix}")
  if median < DEPTH_MEDIAN_MIN_M:
    raise UserError(f"depth {path} has a median of {median:.4g} m, implausible for a room "
                    f"(below {DEPTH_MEDIAN_MIN_M:g} m): looks like normalised or inverse "
                    f"depth; {fix}")


def load_depth(path: str, *, png_scale: float) -> np.ndarray:
  """Reads depth in metres [H, W] from .npy (metres) or a 16-bit PNG (units of png_scale).

  Refused with a UserError naming the file: non-numeric, boolean or complex arrays,
  anything but one 2-D map (singleton axes are dropped), and a median outside
  [DEPTH_MEDIAN_MIN_M, DEPTH_MEDIAN_MAX_M] (millimetres, normalised depth).
  """
  if not path or not os.path.isfile(path):
    raise UserError(f"depth file not found: {path!r}")
  png = not path.lower().endswith(".npy")
  if png:
    if not float(png_scale) > 0 or not math.isfinite(float(png_scale)):
      raise UserError(f"input.depth_png_scale={png_scale} must be a positive number of "
                      "metres per unit")
    raw = _decode(path, _read_bytes(path, "depth"), "depth")
    if raw.ndim != 2 or raw.dtype != np.uint16:
      raise UserError(f"{path}: depth must be .npy or a single-channel 16-bit PNG (this "
                      f"file is {raw.dtype} with {1 if raw.ndim == 2 else raw.shape[2]} "
                      "channel(s))")
    depth = raw.astype(np.float32) * np.float32(png_scale)
  else:
    depth = _load_npy(path)
    if depth.dtype == bool:
      raise UserError(f"depth {path} is boolean (a mask?), not metres")
    if np.iscomplexobj(depth):
      raise UserError(f"depth {path} is complex ({depth.dtype}); depth must be real metres")
    if not (np.issubdtype(depth.dtype, np.integer) or np.issubdtype(depth.dtype, np.floating)):
      raise UserError(f"depth {path} has non-numeric type {depth.dtype}; save float metres")
    while depth.ndim > 2 and depth.shape[0] == 1:  # [1, H, W], [1, H, W, 1], ...
      depth = depth[0]
    while depth.ndim > 2 and depth.shape[-1] == 1:
      depth = depth[..., 0]
    if depth.ndim != 2:
      raise UserError(f"depth {path} must be one 2-D map [H, W], got shape {depth.shape}")
    depth = depth.astype(np.float32)
  _check_depth_values(path, depth, png=png)
  return depth
