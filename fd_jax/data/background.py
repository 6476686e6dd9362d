"""`BackgroundWriter`: file writes on one worker thread, in order, while the caller works on.

  writer = BackgroundWriter()              # or BackgroundWriter(enabled=False): inline
  writer.submit(writers.save_png, path, image)
  ...
  writer.close()                           # waits for every job; raises the first error

- Jobs run one at a time in submission order on a daemon thread (PNG / zlib encoding
  and file I/O release the GIL, so they overlap the caller's numpy / XLA work).
- The first job that raises stops the worker: later jobs are dropped, and the error is
  raised, once, by the next `check`, `submit`, `wait` or `close` (the original
  exception, with its traceback). A failed job leaves no file behind when it writes through
  `fd_jax.data.writers.atomic_write` (every writer does).
- `wait()` returns once every job submitted so far is done; `close()` also stops the
  thread; `abort()` drops the jobs not started, waits for the running one and raises
  nothing (for clean-up paths that are raising already).
- Arguments are used as given, not copied: pass values nobody changes afterwards
  (numpy arrays the caller no longer writes to, immutable JAX arrays).
- `enabled=False` runs every job inside `submit` (same errors, no thread).
"""

from __future__ import annotations

import queue
import threading

__all__ = ["BackgroundWriter"]

_STOP = object()


class BackgroundWriter:
  """See the module docstring."""

  def __init__(self, *, enabled: bool = True, name: str = "fd_jax-writer"):
    self.enabled = bool(enabled)
    self._error = None
    self._raised = False
    self._jobs = queue.Queue()
    self._thread = None
    if self.enabled:
      self._thread = threading.Thread(target=self._work, name=name, daemon=True)
      self._thread.start()

  def _work(self) -> None:
    while True:
      job = self._jobs.get()
      try:
        if job is _STOP:
          return
        if self._error is None:
          fn, args, kwargs = job
          fn(*args, **kwargs)
      except BaseException as e:  # pylint: disable=broad-except  (re-raised by the caller)
        self._error = e
      finally:
        self._jobs.task_done()

  def _raise(self) -> None:
    if self._error is not None and not self._raised:
      self._raised = True
      raise self._error

  def check(self) -> None:
    """Raises the error of a finished job, if any (once); never waits."""
    self._raise()

  def submit(self, fn, *args, **kwargs) -> None:
    """Queues `fn(*args, **kwargs)` (runs it now when disabled); raises the error of an
    earlier job."""
    self._raise()
    if not self.enabled:
      fn(*args, **kwargs)
      return
    if self._thread is None:
      raise RuntimeError("BackgroundWriter is closed")
    self._jobs.put((fn, args, kwargs))

  def wait(self) -> None:
    """Blocks until every job submitted so far is done; raises the first error."""
    if self._thread is not None:
      self._jobs.join()
    self._raise()

  def close(self) -> None:
    """`wait`, then stops the worker thread (later `submit`s fail)."""
    try:
      self.wait()
    finally:
      self._stop()

  def abort(self) -> None:
    """Drops the jobs not started, waits for the running one; never raises."""
    if self._thread is None:
      return
    while True:
      try:
        self._jobs.get_nowait()
      except queue.Empty:
        break
      self._jobs.task_done()
    self._raised = True  # the caller is handling an error of its own
    self._stop()

  def _stop(self) -> None:
    if self._thread is not None:
      self._jobs.put(_STOP)
      self._thread.join()
      self._thread = None
