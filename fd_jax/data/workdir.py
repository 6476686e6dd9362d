"""The staged workdir: a run writes into a staging folder that replaces the workdir as
a whole only when the run succeeds, under a lock (`StagedWorkdir`; the contract is
docs/outputs.md).

  `RUN_MARKER` is the file a committed run leaves in its workdir: it marks the folder as
  replaceable; a non-empty folder without it is foreign and is never replaced unless
  moved aside (`move_aside`, or `StagedWorkdir(..., overwrite=True)`) to
  `WORKDIR.bak-<time>`. `check_writable_folder` probes a destination before any work.
  Paths are strings; every refusal is a UserError naming the folder and the fix.
"""

from __future__ import annotations

import atexit
import contextlib
import datetime
import errno
import fcntl
import glob
import logging
import os
import shutil
import signal
import sys
import tempfile
import threading
import time

from fd_jax.data import writers
from fd_jax.errors import UserError

__all__ = ["StagedWorkdir", "move_aside", "check_writable_folder", "RUN_MARKER"]

# The file a committed run leaves in its workdir: it marks the folder as replaceable.
RUN_MARKER = ".fd_jax_run.json"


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
    writers.save_png(stage.file("views", "+10.png"), image)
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
    writers.save_json(
        os.path.join(self.path, RUN_MARKER),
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
