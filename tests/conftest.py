"""Session setup of the test suite.

* tests/ is importable (reference_rasterizer, tiny_models, browser helpers).
* JAX's persistent compilation cache points at a folder of this test session
  (JAX_COMPILATION_CACHE_DIR, unless the caller set one), so the pytest-xdist workers and
  the programs the tests start as subprocesses (they inherit the environment) reuse each
  other's compiled executables instead of compiling the same shapes again. The folder is
  removed when the session ends.
* The rasterizer's path is decided once, up front, and printed at the top of the output:
  the native CPU kernels, or the XLA paths with the reason. Where a C++ compiler exists, or
  FD_JAX_KERNELS=native is set (CI does), a failed kernel build stops the session with
  the compiler's error instead of letting every rasterizer test silently run the XLA paths.
* Each xdist worker runs the native kernels on one thread (FD_JAX_NATIVE_THREADS=1 unless
  set): two workers on two cores, not four threads fighting for them.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

_OWN_CACHE = "FD_JAX_TEST_OWNS_JAX_CACHE"
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
  os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="fd_jax-test-jax-cache-")
  os.environ[_OWN_CACHE] = os.environ["JAX_COMPILATION_CACHE_DIR"]
# Cache what takes a while to compile; tiny programs compile faster than a disk round trip.
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")
if os.environ.get("PYTEST_XDIST_WORKER"):
  os.environ.setdefault("FD_JAX_NATIVE_THREADS", "1")


def _rasterizer_path() -> str:
  """One line naming the rasterizer path of this session; exits the session when the
  native kernels should build here and do not."""
  import jax  # pylint: disable=import-outside-toplevel
  from fd_jax.errors import UserError  # pylint: disable=import-outside-toplevel
  from fd_jax.splatting import native  # pylint: disable=import-outside-toplevel
  try:
    info = native.describe()
  except UserError as e:  # FD_JAX_KERNELS=native where they cannot build, or a bad value
    pytest.exit(f"fd_jax tests: {e}", returncode=3)
  chose_xla = os.environ.get("FD_JAX_KERNELS", "auto").strip().lower() == "xla"
  has_compiler = native._compiler() is not None  # pylint: disable=protected-access
  if info["path"] == "xla" and not chose_xla and jax.default_backend() == "cpu" and has_compiler:
    pytest.exit("fd_jax tests: a C++ compiler is here but the native CPU kernels did not "
                f"build: {info['reason']} (fix the build, or run with FD_JAX_KERNELS=xla "
                "to test the XLA paths alone)", returncode=3)
  return native.summary(info)


def pytest_sessionstart(session):
  """Prints the rasterizer path first (also under -q, which hides report headers)."""
  if os.environ.get("PYTEST_XDIST_WORKER"):
    return  # the controller has checked and printed it
  line = f"fd_jax rasterizer: {_rasterizer_path()}"
  reporter = session.config.pluginmanager.get_plugin("terminalreporter")
  if reporter is not None:
    reporter.write_line(line)


def pytest_unconfigure(config):  # pylint: disable=unused-argument
  own = os.environ.get(_OWN_CACHE)
  if own and not os.environ.get("PYTEST_XDIST_WORKER"):
    shutil.rmtree(own, ignore_errors=True)
