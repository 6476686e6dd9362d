"""Progress lines shared by the programs: `[  12.3s] message`, with an ETA for loops.

`log = ProgressLog(path)`; `log("msg")` prints (flushed) and keeps the line;
`log.eta(done, total)` -> "elapsed 12s, ETA 30s" (linear in the steps done);
`log.save()` writes every line to `path` atomically (nothing when `path` is None).
"""

from __future__ import annotations

import os
import time

__all__ = ["ProgressLog"]


class ProgressLog:

  def __init__(self, path: str | None = None):
    self.lines: list[str] = []
    self.path = path
    self.t0 = time.perf_counter()

  def elapsed(self) -> float:
    return time.perf_counter() - self.t0

  def __call__(self, msg: str) -> None:
    line = f"[{self.elapsed():7.1f}s] {msg}"
    print(line, flush=True)
    self.lines.append(line)

  def eta(self, done: int, total: int) -> str:
    """'elapsed 12s, ETA 30s' after `done` of `total` similar steps ('elapsed 0s' at 0)."""
    elapsed = self.elapsed()
    if not done:
      return f"elapsed {elapsed:.0f}s"
    return f"elapsed {elapsed:.0f}s, ETA {elapsed / done * (total - done):.0f}s"

  def save(self, mode: str = "w") -> None:
    """All lines to `path`: written whole through a temporary file (mode 'w'), or
    appended (mode 'a')."""
    if self.path is None:
      return
    text = "\n".join(self.lines) + "\n"
    if mode == "a":
      with open(self.path, "a", encoding="utf-8") as f:
        f.write(text)
      return
    tmp = f"{self.path}.tmp-{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as f:
      f.write(text)
    os.replace(tmp, self.path)
