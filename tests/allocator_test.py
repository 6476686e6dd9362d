"""fd_jax.allocator: the programs' glibc setting (each case in a fresh interpreter: the
setting is once per process)."""

import os
import platform
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"


def _applied(env_value=None):
  env = dict(os.environ)
  env.pop("FD_JAX_MALLOC", None)
  if env_value is not None:
    env["FD_JAX_MALLOC"] = env_value
  code = ("from fd_jax import allocator; a = allocator.reuse_freed_memory(); "
          "b = allocator.reuse_freed_memory(); assert a == b; print(a)")
  out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, check=True,
                       capture_output=True, text=True).stdout.strip()
  return out == "True"


@pytest.mark.skipif(not GLIBC, reason="glibc only")
def test_applied_on_glibc_once_per_process():
  assert _applied()


def test_system_keeps_the_allocator_as_it_is():
  assert not _applied("system")


_TOUCH_TWICE = """
import ctypes, resource, sys
from fd_jax import allocator
if sys.argv[1] == "reuse":
  assert allocator.reuse_freed_memory()
libc = ctypes.CDLL(None)
libc.malloc.restype = ctypes.c_void_p
libc.free.argtypes = [ctypes.c_void_p]
size = 64 << 20
first = libc.malloc(size); ctypes.memset(first, 1, size); libc.free(first)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
second = libc.malloc(size); ctypes.memset(second, 1, size)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(not GLIBC, reason="glibc only")
@pytest.mark.parametrize("mode", ["reuse", "system"])
def test_a_freed_large_block_is_reused_warm(mode):
  # The point of the setting: a second 64 MiB block comes from the heap the first was
  # freed to, so touching it faults no pages in again; by default glibc maps it afresh.
  faults = int(subprocess.run([sys.executable, "-c", _TOUCH_TWICE, mode], cwd=ROOT,
                              check=True, capture_output=True, text=True).stdout.strip())
  if mode == "reuse":
    assert faults < 1000, faults
  else:  # 16,384 pages of 4 KiB (fewer with transparent huge pages)
    assert faults >= 30, faults
