"""File I/O: input images and depth, atomic outputs, strict JSON, media and the workdir.

  Images are returned as float32 [H, W, 3] in [0, 1] (8- and 16-bit PNG/JPEG; gray and
  RGBA are converted with a logged note); a truncated or corrupt file is an error, not a
  decoder warning. Depth is float32 [H, W] camera z in metres: `.npy` in metres, or a
  16-bit PNG in units of `png_scale` metres (0.001 = mm); values must be plausible for a
  room (median between `DEPTH_MEDIAN_MIN_M` and `DEPTH_MEDIAN_MAX_M`).
  Every file is written to a temporary name and renamed. JSON is strict: NaN and
  infinities are written as null (`json_safe`). A run writes into a staging folder that
  replaces the workdir as a whole only when it succeeds, under a lock (`StagedWorkdir`;
  the contract is docs/outputs.md).
"""

from __future__ import annotations

import atexit
import contextlib
import datetime
import errno
import fcntl
import glob
import io as pyio
import json
import logging
import math
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
import warnings

import cv2
import numpy as np
from PIL import Image

from fd_jax.errors import UserError

__all__ = [
    "load_image",
    "load_depth",
    "atomic_write",
    "json_safe",
    "dumps_json",
    "save_png",
    "save_json",
    "save_npz",
    "save_gif",
    "save_mp4",
    "StagedWorkdir",
    "move_aside",
    "check_writable_folder",
    "to_uint8",
    "RUN_MARKER",
    "DEPTH_MEDIAN_MIN_M",
    "DEPTH_MEDIAN_MAX_M",
]

# Median depth outside this range is not metres in a room: millimetres (x1000) or a
# normalised / inverse depth (values around 1e-3) are the usual slips.
DEPTH_MEDIAN_MIN_M = 0.01
DEPTH_MEDIAN_MAX_M = 100.0
# The file a committed run leaves in its workdir: it marks the folder as replaceable.
RUN_MARKER = ".fd_jax_run.json"

# Decoder messages (libjpeg, libpng) that mean the pixels are not what the file claims.
_CORRUPTION_MARKERS = ("premature end", "corrupt", "libpng error", "invalid", "bogus",
                       "truncat", "incorrect data check", "crc error", "bad huffman")


# --- reading --------------------------------------------------------------------------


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


def to_uint8(image: np.ndarray) -> np.ndarray:
  arr = np.nan_to_num(np.asarray(image, np.float32), nan=0.0, posinf=1.0, neginf=0.0)
  return np.clip(np.round(arr * 255.0), 0, 255).astype(np.uint8)


# --- writing --------------------------------------------------------------------------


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


def save_png(path: str, image: np.ndarray) -> None:
  """float [H,W,3] / [H,W] in [0,1], or bool masks, as an 8-bit PNG."""
  arr = np.asarray(image)
  arr = (arr.astype(np.uint8) * 255) if arr.dtype == bool else to_uint8(arr)
  with atomic_write(path) as f:
    Image.fromarray(arr).save(f, format="PNG")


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


# --- the workdir ----------------------------------------------------------------------


def check_writable_folder(path: str, what: str = "workdir", *, is_file: bool = False) -> None:
  """Raises a UserError unless `path`'s parent exists or can be created and accepts new
  entries (probed with a temporary folder, removed again), and `path` is a folder (or,
  with `is_file`, not one). Creates missing parents."""
  path = os.path.abspath(path)
  parent = os.path.dirname(path)
  if is_file and os.path.isdir(path):
    raise UserError(f"{what} {path} is a folder; give a file name")
  if not is_file and os.path.exists(path) and not os.path.isdir(path):
    raise UserError(f"{what} {path} exists and is not a folder")
  try:
    os.makedirs(parent, exist_ok=True)
  except OSError as e:
    raise UserError(f"cannot create the {what}'s parent {parent}: {e.strerror}") from None
  for folder in (parent, path) if os.path.isdir(path) and not is_file else (parent,):
    try:
      os.rmdir(tempfile.mkdtemp(dir=folder, prefix=".probe-"))
    except OSError as e:
      raise UserError(f"{what} {path} is not writable ({folder}: {e.strerror})") from None
    if not os.access(folder, os.W_OK):
      raise UserError(f"{what} {path} is not writable ({folder})")


def _is_previous_run(workdir: str) -> bool:
  return os.path.isfile(os.path.join(workdir, RUN_MARKER))


def _is_foreign(workdir: str) -> bool:
  """A non-empty folder that no fd_jax run committed."""
  return (os.path.isdir(workdir) and bool(os.listdir(workdir))
          and not _is_previous_run(workdir))


def _aside_name(workdir: str) -> str:
  stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
  candidate, n = f"{workdir}.bak-{stamp}", 1
  while os.path.lexists(candidate):
    n += 1
    candidate = f"{workdir}.bak-{stamp}-{n}"
  return candidate


class _Lock:
  """An exclusive flock on `parent/.NAME.lock` holding the owner's pid; the kernel
  drops it when the process dies, so a killed run never leaves a stale lock."""

  def __init__(self, workdir: str):
    parent, name = os.path.split(workdir)
    self.path = os.path.join(parent, f".{name}.lock")
    self.workdir = workdir
    self.fd = None

  def _holder(self, fd) -> str:
    for _ in range(20):  # the holder writes its pid right after locking
      os.lseek(fd, 0, os.SEEK_SET)
      text = os.read(fd, 64).decode("ascii", "replace").strip()
      if text:
        return text
      time.sleep(0.01)
    return "unknown"

  def acquire(self) -> None:
    for _ in range(10):
      try:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
      except OSError as e:
        raise UserError(f"workdir {self.workdir} is not writable (cannot create "
                        f"{self.path}: {e.strerror})") from None
      try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
      except OSError as e:
        if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
          os.close(fd)
          raise
        holder = self._holder(fd)
        os.close(fd)
        raise UserError(f"workdir {self.workdir} is in use by another run (pid {holder}); "
                        "wait for it to finish or choose another --workdir") from None
      try:  # the file may have been unlinked by a finishing holder: lock the new one
        same = os.path.samestat(os.fstat(fd), os.stat(self.path))
      except FileNotFoundError:
        same = False
      if same:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode("ascii"))
        self.fd = fd
        return
      os.close(fd)
    raise UserError(f"could not lock workdir {self.workdir} ({self.path} keeps changing)")

  def release(self) -> None:
    if self.fd is None:
      return
    with contextlib.suppress(FileNotFoundError):
      os.unlink(self.path)
    os.close(self.fd)
    self.fd = None


_SIGNALS = tuple(getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n))


def _raise_exit(signum, frame):
  del frame
  raise SystemExit(128 + signum)


class StagedWorkdir:
  """A locked staging folder that replaces `workdir` as a whole on `commit()`.

    stage = StagedWorkdir(workdir)       # or: with StagedWorkdir(workdir) as stage:
    save_png(stage.file("views", "+10.png"), image)
    stage.commit()                       # on failure: stage.discard()

  - Exclusive: a second StagedWorkdir on the same workdir (any process) raises a
    UserError naming the holder's pid until the first commits or discards.
  - Replace: after `commit()` the workdir holds exactly the staged files plus
    RUN_MARKER; a previous run's files are gone. A non-empty folder without RUN_MARKER
    is refused (UserError) unless `overwrite=True`, which moves it aside to
    `WORKDIR.bak-<time>` at commit.
  - Clean-up: `discard()`, SIGTERM / SIGHUP (turned into SystemExit while the stage is
    open, if no handler was installed) and SIGINT (KeyboardInterrupt) remove the staging
    folder; staging folders of killed runs are removed by the next run on the workdir.
  """

  def __init__(self, workdir: str, *, overwrite: bool = False):
    self.workdir = os.path.abspath(workdir)
    self.overwrite = bool(overwrite)
    self.moved_aside = None
    self._done = False
    parent, name = os.path.split(self.workdir)
    if not name:
      raise UserError(f"workdir {workdir!r} must be a folder below a parent, not a root")
    check_writable_folder(self.workdir)
    self._lock = _Lock(self.workdir)
    self._lock.acquire()
    try:
      for stale in (glob.glob(os.path.join(parent, glob.escape(f".{name}.partial-") + "*"))
                    + glob.glob(os.path.join(parent, glob.escape(f".{name}.old-") + "*"))):
        logging.info("removing %s, left by an interrupted run", stale)
        shutil.rmtree(stale, ignore_errors=True)
      if _is_foreign(self.workdir) and not self.overwrite:
        raise UserError(f"workdir {self.workdir} is not empty and holds no fd_jax run (no "
                        f"{RUN_MARKER}); choose a new or empty folder, or pass --overwrite "
                        "to move it aside")
      try:
        self.path = tempfile.mkdtemp(dir=parent, prefix=f".{name}.partial-{os.getpid()}-")
      except OSError as e:
        raise UserError(f"workdir {self.workdir} is not writable: {e.strerror}") from None
    except BaseException:
      self._lock.release()
      raise
    self._handlers = {}
    atexit.register(self.discard)  # an exit that skips the caller's clean-up
    if threading.current_thread() is threading.main_thread():
      for sig in _SIGNALS:
        if signal.getsignal(sig) in (signal.SIG_DFL, None):
          self._handlers[sig] = signal.signal(sig, _raise_exit)

  def __enter__(self) -> "StagedWorkdir":
    return self

  def __exit__(self, exc_type, exc, tb) -> None:
    if exc_type is None:
      self.commit()
    else:
      self.discard()

  def file(self, *parts: str) -> str:
    """A path inside the staging folder (its folders created)."""
    path = os.path.join(self.path, *parts)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    return path

  def commit(self) -> None:
    """Makes the staged files the workdir (see the class docstring); then unlocks."""
    if self._done:
      raise RuntimeError(f"workdir stage of {self.workdir} was already committed or discarded")
    parent, name = os.path.split(self.workdir)
    save_json(os.path.join(self.path, RUN_MARKER),
              {"format": 1, "pid": os.getpid(), "argv": list(sys.argv),
               "committed_utc": datetime.datetime.now(datetime.timezone.utc).isoformat()})
    old, moved = None, None
    blocked = _SIGNALS + (signal.SIGINT,)
    previous_mask = signal.pthread_sigmask(signal.SIG_BLOCK, blocked)
    try:
      if os.path.isdir(self.workdir):
        if _is_foreign(self.workdir):
          if not self.overwrite:
            raise UserError(f"workdir {self.workdir} was filled by something else during "
                            "the run; nothing replaced")
          moved = _aside_name(self.workdir)
        else:
          old = tempfile.mkdtemp(dir=parent, prefix=f".{name}.old-{os.getpid()}-")
          moved = os.path.join(old, name)
        os.rename(self.workdir, moved)
      os.rename(self.path, self.workdir)
      self._done = True
      if old is None:
        self.moved_aside = moved
    except BaseException:
      if moved and not os.path.lexists(self.workdir):
        os.rename(moved, self.workdir)  # put the previous contents back
      raise
    finally:
      signal.pthread_sigmask(signal.SIG_SETMASK, previous_mask)
      if not self._done:
        self.discard()
    if old is not None:
      shutil.rmtree(old, ignore_errors=True)
    if self.moved_aside:
      print(f"note: moved the previous contents of {self.workdir} to {self.moved_aside}",
            file=sys.stderr)
    self._finish()

  def discard(self) -> None:
    """Removes the staging folder (the workdir is untouched); safe to call twice."""
    if not self._done:
      shutil.rmtree(self.path, ignore_errors=True)
      self._done = True
    self._finish()

  def _finish(self) -> None:
    atexit.unregister(self.discard)
    self._lock.release()
    for sig, handler in self._handlers.items():
      signal.signal(sig, handler)
    self._handlers = {}


def move_aside(workdir: str) -> str | None:
  """Renames a non-empty `workdir` that holds no fd_jax run to `WORKDIR.bak-<time>`
  (under the workdir's lock) and returns the new name; None when there was nothing to
  move (missing, empty, or a previous run, which a run replaces anyway)."""
  workdir = os.path.abspath(workdir)
  check_writable_folder(workdir)
  lock = _Lock(workdir)
  lock.acquire()
  try:
    if not _is_foreign(workdir):
      return None
    target = _aside_name(workdir)
    os.rename(workdir, target)
    return target
  finally:
    lock.release()
