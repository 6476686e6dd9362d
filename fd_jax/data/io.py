"""File I/O: input images and depth, atomic outputs, and the staged workdir.

  Images are returned as float32 [H, W, 3] in [0, 1] (8- and 16-bit PNG/JPEG; gray and
  RGBA are converted with a logged note). Depth is float32 [H, W] camera z in metres:
  `.npy` in metres, or a 16-bit PNG in units of `png_scale` metres (0.001 = mm).
  Every file is written to a temporary name and renamed; a run writes into a staging
  folder that replaces the workdir only when it succeeds (`StagedWorkdir`), so a failed
  or interrupted run leaves no partial output.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import tempfile

import cv2
import numpy as np
from PIL import Image

from fd_jax.errors import UserError

__all__ = [
    "load_image",
    "load_depth",
    "atomic_write",
    "save_png",
    "save_json",
    "save_npz",
    "save_gif",
    "save_mp4",
    "StagedWorkdir",
    "to_uint8",
]


def load_image(path: str) -> np.ndarray:
  """Reads an RGB image as float32 [H, W, 3] in [0, 1]."""
  if not path or not os.path.isfile(path):
    raise UserError(f"input image not found: {path!r}; pass --config.input.image=FILE")
  raw = cv2.imread(path, cv2.IMREAD_UNCHANGED)
  if raw is None:
    raise UserError(f"cannot read {path} as an image (PNG or JPEG expected)")
  if raw.dtype == np.uint16:
    img = raw.astype(np.float32) / 65535.0
  elif raw.dtype == np.uint8:
    img = raw.astype(np.float32) / 255.0
  else:
    raise UserError(f"{path}: unsupported image sample type {raw.dtype}; use 8 or 16 bit")
  if img.ndim == 2:
    logging.info("%s is grayscale; replicating it to RGB", path)
    return np.repeat(img[..., None], 3, -1)
  if img.shape[2] == 4:
    logging.info("%s has an alpha channel; it is dropped", path)
    img = img[..., :3]
  elif img.shape[2] != 3:
    raise UserError(f"{path}: {img.shape[2]} channels; expected gray, RGB or RGBA")
  return np.ascontiguousarray(img[..., ::-1])  # BGR -> RGB


def load_depth(path: str, *, png_scale: float) -> np.ndarray:
  """Reads depth in metres from .npy (metres) or 16-bit PNG (units of png_scale)."""
  if not os.path.isfile(path):
    raise UserError(f"depth file not found: {path!r}")
  if path.lower().endswith(".npy"):
    try:
      depth = np.load(path, allow_pickle=False)
    except ValueError as e:
      raise UserError(f"cannot read depth {path}: {e}") from None
    depth = np.squeeze(depth)
  else:
    raw = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if raw is None or raw.ndim != 2 or raw.dtype != np.uint16:
      raise UserError(f"{path}: depth must be .npy or a single-channel 16-bit PNG")
    depth = raw.astype(np.float32) * png_scale
  if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.number):
    raise UserError(f"{path}: depth must be a 2-D numeric array, got shape {depth.shape}")
  return depth.astype(np.float32)


def to_uint8(image: np.ndarray) -> np.ndarray:
  return np.clip(np.round(np.asarray(image, np.float32) * 255.0), 0, 255).astype(np.uint8)


@contextlib.contextmanager
def atomic_write(path: str, mode: str = "wb"):
  """Yields a temp file next to `path` (its folder created); renames it over `path`
  only on success."""
  directory = os.path.dirname(os.path.abspath(path))
  os.makedirs(directory, exist_ok=True)
  fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=os.path.basename(path))
  try:
    with os.fdopen(fd, mode) as f:
      yield f
    os.replace(tmp, path)
  except BaseException:
    with contextlib.suppress(FileNotFoundError):
      os.unlink(tmp)
    raise


def save_png(path: str, image: np.ndarray) -> None:
  """float [H,W,3] / [H,W] in [0,1], or bool masks, as an 8-bit PNG."""
  arr = np.asarray(image)
  arr = (arr.astype(np.uint8) * 255) if arr.dtype == bool else to_uint8(arr)
  with atomic_write(path) as f:
    Image.fromarray(arr).save(f, format="PNG")


def save_json(path: str, obj) -> None:
  with atomic_write(path, "w") as f:
    json.dump(obj, f, indent=2, sort_keys=False)
    f.write("\n")


def save_npz(path: str, **arrays) -> None:
  with atomic_write(path) as f:
    np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()})


def save_gif(path: str, frames, *, fps: float = 8.0) -> None:
  images = [Image.fromarray(to_uint8(f)) for f in frames]
  with atomic_write(path) as f:
    images[0].save(f, format="GIF", save_all=True, append_images=images[1:],
                   duration=int(1000 / fps), loop=0)


def save_mp4(path: str, frames, *, fps: float = 12.0) -> None:
  """Frames float [H,W,3] in [0,1] as an MPEG-4 (mp4v) video; odd sizes are padded.

  Raises RuntimeError when this OpenCV build cannot encode mp4v.
  """
  frames = [to_uint8(f) for f in frames]
  h, w = frames[0].shape[:2]
  ph, pw = h + h % 2, w + w % 2
  directory = os.path.dirname(os.path.abspath(path))
  fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=".mp4")
  os.close(fd)
  try:
    writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (pw, ph))
    if not writer.isOpened():
      raise RuntimeError("this OpenCV build cannot write mp4v video")
    for f in frames:
      f = np.pad(f, ((0, ph - h), (0, pw - w), (0, 0)), mode="edge")
      writer.write(np.ascontiguousarray(f[..., ::-1]))  # RGB -> BGR
    writer.release()
    os.replace(tmp, path)
  except BaseException:
    with contextlib.suppress(FileNotFoundError):
      os.unlink(tmp)
    raise


class StagedWorkdir:
  """A staging folder that becomes `workdir` on success and vanishes on failure.

  Existing files in `workdir` are kept unless the run writes a file of the same name.
  """

  def __init__(self, workdir: str):
    self.workdir = os.path.abspath(workdir)
    parent = os.path.dirname(self.workdir)
    try:
      os.makedirs(parent, exist_ok=True)
    except OSError as e:
      raise UserError(f"cannot create the workdir's parent {parent}: {e.strerror}") from None
    if os.path.exists(self.workdir) and not os.path.isdir(self.workdir):
      raise UserError(f"workdir {self.workdir} exists and is not a folder")
    if not os.access(parent, os.W_OK) or (os.path.isdir(self.workdir)
                                          and not os.access(self.workdir, os.W_OK)):
      raise UserError(f"workdir {self.workdir} is not writable")
    self.path = tempfile.mkdtemp(dir=parent, prefix=f".{os.path.basename(self.workdir)}.partial-")

  def file(self, *parts: str) -> str:
    path = os.path.join(self.path, *parts)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    return path

  def commit(self) -> None:
    os.makedirs(self.workdir, exist_ok=True)
    for root, _, files in os.walk(self.path):
      rel = os.path.relpath(root, self.path)
      dest_dir = os.path.normpath(os.path.join(self.workdir, rel))
      os.makedirs(dest_dir, exist_ok=True)
      for name in files:
        os.replace(os.path.join(root, name), os.path.join(dest_dir, name))
    shutil.rmtree(self.path, ignore_errors=True)

  def discard(self) -> None:
    shutil.rmtree(self.path, ignore_errors=True)
