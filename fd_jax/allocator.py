"""Process-wide allocator setting the programs apply: reuse freed memory.

XLA:CPU allocates every large temporary and output afresh each call. glibc serves
blocks above its mmap threshold (at most 32 MiB) with a new mapping and unmaps them on
free, so every call page-faults its big buffers in again; in the virtual machines this
project is measured on a fault costs ~2.5 us per 4 KiB page, and the faults were about
half of a full-resolution render (BENCHMARKS.md, "Page faults"). `reuse_freed_memory()`
makes glibc serve them from its heap instead and keep what is freed (mallopt:
M_MMAP_MAX = 0, M_TRIM_THRESHOLD = 2 GiB), so the next call reuses warm pages. The
cost: the process keeps its peak heap (memory is reused, not returned to the OS).

Every program in experiments/ and benchmarks/ calls it at start (`fd_jax.cli.run`,
`rasterize_bench.py`); a library user may call it too. FD_JAX_MALLOC=system leaves the
allocator as it is. Elsewhere than glibc (macOS, musl) it does nothing.
"""

from __future__ import annotations

import ctypes
import os
import platform

__all__ = ["reuse_freed_memory"]

_M_TRIM_THRESHOLD = -1  # glibc malloc.h
_M_MMAP_MAX = -4
_applied: list[bool] = []


def reuse_freed_memory() -> bool:
  """Applies the setting (once per process); True when glibc took it."""
  if _applied:
    return _applied[0]
  ok = False
  if os.environ.get("FD_JAX_MALLOC", "").strip().lower() != "system" and (
      platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"):
    try:
      libc = ctypes.CDLL(None)
      ok = bool(libc.mallopt(_M_MMAP_MAX, 0)) and bool(libc.mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))
    except (OSError, AttributeError):
      ok = False
  _applied.append(ok)
  return ok
