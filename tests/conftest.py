"""Session setup of the test suite.

* tests/ is importable (reference_rasterizer, tiny_models, browser helpers).
* JAX's persistent compilation cache (JAX_COMPILATION_CACHE_DIR, unless the caller set
  one) points at `jax-tests/` in fd_jax's cache folder, beside the native kernels'
  (FD_JAX_CACHE_DIR, default ~/.cache/fd_jax; FD_JAX_TEST_JAX_CACHE names another folder,
  `session` a temporary folder of this session, removed at its end: a cold run). The
  pytest-xdist workers and the programs the tests start as subprocesses (they inherit the
  environment) reuse each other's compiled executables, and a later `make test` reuses
  this one's: the suite's CPU time is mostly XLA compiling the same programs. Entries are
  keyed by the lowered program, the compile options and the jax/jaxlib versions, so a
  changed function compiles afresh, and clones of the repository share it. The folder is
  kept under 2 GB by `prune_compile_cache` at the end of a session (oldest entries first),
  not by JAX's own size limit: with JAX_COMPILATION_CACHE_MAX_SIZE set, every write
  lists, stats and reads the access time of every entry under a lock shared by all
  processes (0.24 s a write at 6,000 entries, measured), which made a cold suite's
  thousands of writes cost minutes.
* Test files run heaviest first (`_HEAVY_FIRST`), so the last file a worker takes is a
  short one and the two workers finish together.
* The rasterizer's path is decided once, up front, and printed at the top of the output:
  the native CPU kernels, or the XLA paths with the reason. Where a C++ compiler exists, or
  FD_JAX_KERNELS=native is set (CI does), a failed kernel build stops the session with
  the compiler's error instead of letting every rasterizer test silently run the XLA paths.
* The files that mostly compile small programs (`_COMPILE_BOUND`) compile them with XLA's
  expensive backend passes off; the rest keep JAX's default.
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
_OURS = "JAX_COMPILATION_CACHE_DIR" not in os.environ  # a folder the caller chose is theirs
USER_CACHE_LIMIT = "JAX_COMPILATION_CACHE_MAX_SIZE" in os.environ  # then JAX evicts as told
if _OURS:
  _cache = os.environ.get("FD_JAX_TEST_JAX_CACHE") or os.path.join(
      os.environ.get("FD_JAX_CACHE_DIR") or os.path.join(
          os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "fd_jax"),
      "jax-tests")
  if _cache == "session":
    _cache = tempfile.mkdtemp(prefix="fd_jax-test-jax-cache-")
    os.environ[_OWN_CACHE] = _cache
  os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
# Every executable: a warm cache then skips nearly all compiling (measured on
# native_kernels_test + rasterizer_test: 362 CPU s cold, 79 warm), and writing the small
# ones costs little (18 MB for those two files). No JAX_COMPILATION_CACHE_MAX_SIZE (see
# the module docstring): the session prunes the folder once, at its end.
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
CACHE_LIMIT_BYTES = 2 << 30

# The files that cost most CPU in a cold run (docs/results.md, "Test suite time"), run
# first in this order (make test passes --no-loadscope-reorder, so xdist keeps it); the
# rest follow in their usual order. A file missing here only runs later.
_HEAVY_FIRST = (
    "native_kernels_test.py", "rasterizer_test.py", "optimise_test.py", "fidelity_test.py",
    "flash3d_test.py", "motorcycle_stereo_test.py", "executor_test.py", "stages_test.py",
    "evaluation_test.py", "complete_scene_test.py", "pipeline_stages_test.py",
    "evaluate_test.py", "cli_errors_test.py", "docs_snippets_test.py", "losses_test.py",
    "binning_test.py", "outputs_test.py", "compositing_test.py", "events_test.py",
    "batch_test.py", "viewer_test.py", "diffusion_inpaint_test.py",
)
if os.environ.get("PYTEST_XDIST_WORKER"):
  os.environ.setdefault("FD_JAX_NATIVE_THREADS", "1")

# Files whose cost is compiling many small programs, not running them: they compile with
# XLA's backend optimisations off (`jax_disable_most_optimizations`: LLVM without its
# expensive passes; the same HLO, so the same operations in the same order). Measured cold
# (docs/results.md, "Test suite time"): these files' CPU -13 to -29 %, about 100 CPU s in
# all; files that compute (the pipeline's runs, the photographs at native size) get slower
# that way, so every other file, and the programs their tests start, keep the default.
_COMPILE_BOUND = ("native_kernels_test.py", "rasterizer_test.py", "optimise_test.py")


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


@pytest.fixture(autouse=True, scope="module")
def _xla_optimisation_level(request):
  """_COMPILE_BOUND files (and the programs their tests start) compile without XLA's
  expensive backend passes."""
  if os.path.basename(str(request.node.path)) not in _COMPILE_BOUND:
    yield
    return
  import jax  # pylint: disable=import-outside-toplevel
  name = "jax_disable_most_optimizations"
  before = bool(jax.config.read(name))
  jax.config.update(name, True)
  try:
    with pytest.MonkeyPatch.context() as mp:
      mp.setenv("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
      yield
  finally:
    jax.config.update(name, before)


def pytest_collection_modifyitems(session, config, items):  # pylint: disable=unused-argument
  """Heaviest files first (a stable sort: each file's tests keep their order, and every
  xdist worker collects the same order)."""
  rank = {name: i for i, name in enumerate(_HEAVY_FIRST)}
  items.sort(key=lambda item: rank.get(os.path.basename(str(item.fspath)), len(rank)))


def pytest_sessionstart(session):
  """Prints the rasterizer path first (also under -q, which hides report headers)."""
  if os.environ.get("PYTEST_XDIST_WORKER"):
    return  # the controller has checked and printed it
  line = f"fd_jax rasterizer: {_rasterizer_path()}"
  reporter = session.config.pluginmanager.get_plugin("terminalreporter")
  if reporter is not None:
    reporter.write_line(line)


def prune_compile_cache(path: str, limit_bytes: int = CACHE_LIMIT_BYTES) -> list[str]:
  """Deletes the oldest files of the compilation cache folder `path` (by modification
  time: JAX writes an entry once and never touches it again) until the rest hold at most
  `limit_bytes`; returns the names deleted. A missing folder, or one already under the
  limit, is left as it is. A file another session is reading stays readable (POSIX), and
  an entry deleted under a running session is only compiled again."""
  try:
    entries = [e for e in os.scandir(path) if e.is_file(follow_symlinks=False)]
  except FileNotFoundError:
    return []
  stats = sorted((st.st_mtime_ns, e.name, st.st_size) for e in entries for st in [e.stat()])
  total = sum(size for _, _, size in stats)
  deleted = []
  for _, name, size in stats:
    if total <= limit_bytes:
      break
    try:
      os.remove(os.path.join(path, name))
    except FileNotFoundError:
      pass
    total -= size
    deleted.append(name)
  return deleted


def pytest_unconfigure(config):  # pylint: disable=unused-argument
  if os.environ.get("PYTEST_XDIST_WORKER"):
    return  # the controller cleans up once, after every worker has ended
  own = os.environ.get(_OWN_CACHE)
  if own:
    shutil.rmtree(own, ignore_errors=True)
  elif _OURS:
    prune_compile_cache(os.environ["JAX_COMPILATION_CACHE_DIR"])
