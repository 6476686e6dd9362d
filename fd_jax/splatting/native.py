"""The rasterizer's hot loops as native XLA:CPU custom calls (XLA FFI, `native_kernels.cc`).

Three kernels, each what an XLA path of the rasterizer computes, one tile or one
Gaussian at a time with its state in registers instead of as many XLA:CPU fusions that
write it out between them (BENCHMARKS.md, "Native CPU kernels"):
  * `forward` / `backward`: the tile compositing (`compositing.forward_loop`,
    `compositing.backward_loop`); the backward sums each slot's gradient into its
    table row itself (no [C, T, 10] intermediate, no scatter);
  * `bin_gaussians`: the sorted per-tile lists (`binning.bin_gaussians`) by one radix sort of
    the Gaussians' depths and counting, bit-identical to the XLA path's;
  * `sh_to_color`: the spherical-harmonics colour (`sh.sh_to_color`) with its VJP.
Same rules, same formulas; results equal to float32 rounding (the lists exactly);
float32 and float64.

Which path runs (`backend()`), chosen when a render is traced:
  * the environment variable FD_JAX_KERNELS = `auto` (default), `native` or `xla`;
  * `auto` takes the native kernels when JAX's default backend is the CPU and they
    build, the XLA paths otherwise (GPU and TPU always run the XLA paths);
  * `native` fails with a clear error (`UserError`: the programs print one line) when
    the kernels cannot be built or JAX does not run on the CPU.

The kernels are compiled on first use with the machine's C++ compiler ($CXX, else g++,
else c++, else clang++; `-O3 -march=native`, the headers of the installed jaxlib), ~20
s of CPU, into $FD_JAX_CACHE_DIR (default ~/.cache/fd_jax)/native/<hash of source, flags,
compiler, jax, its FFI headers and CPU>/ and reused from there; `main()` builds them
ahead of time (`make setup` does). Without a compiler `auto` falls back to the XLA
paths with one warning. The source compiles without warnings under -Wall -Wextra (the
jaxlib headers included as system headers); a compiler that warns is logged once per
build.

Threads (`_threads()`): FD_JAX_NATIVE_THREADS when set, else the CPUs this process may
run on (os.sched_getaffinity), at most the cgroup CPU quota rounded up (cgroup v2
`cpu.max`, v1 `cpu.cfs_quota_us / cpu.cfs_period_us`, of the process's cgroup and its
ancestors: what a container's `--cpus` sets). The backward's memory does not grow with
the thread count and its gradient is the same bits for every count (native_composite.h).

Errors: the kernels check every operand's shape and the SH degree, and turn any C++
exception (a failed allocation, a failure in any of their threads) into an XLA error
that JAX raises in Python with the kernel's message; a thread that cannot be started
leaves its work to the others.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import logging
import math
import os
import pathlib
import platform
import shutil
import subprocess
import sys
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

from fd_jax.errors import UserError
from fd_jax.splatting import sh as sh_lib

__all__ = ["backend", "available", "describe", "summary", "build", "bin_gaussians", "forward",
           "backward", "sh_to_color", "NativeBuildError"]

SOURCE = pathlib.Path(__file__).with_name("native_kernels.cc")  # includes native_*.h beside it
_FLAGS = ("-O3", "-march=native", "-std=c++17", "-shared", "-fPIC", "-pthread", "-Wall",
          "-Wextra", "-Wno-psabi")
# Where the cgroup CPU quota is read (module attributes so tests can point them at fakes).
_CGROUP_ROOT = "/sys/fs/cgroup"
_PROC_CGROUP = "/proc/self/cgroup"
_TARGETS = {
    ("forward", np.dtype(np.float32)): "FdCompositeForwardF32",
    ("forward", np.dtype(np.float64)): "FdCompositeForwardF64",
    ("backward", np.dtype(np.float32)): "FdCompositeBackwardF32",
    ("backward", np.dtype(np.float64)): "FdCompositeBackwardF64",
    ("bin", np.dtype(np.float32)): "FdBinF32",
    ("bin", np.dtype(np.float64)): "FdBinF64",
    ("sh_forward", np.dtype(np.float32)): "FdShForwardF32",
    ("sh_forward", np.dtype(np.float64)): "FdShForwardF64",
    ("sh_backward", np.dtype(np.float32)): "FdShBackwardF32",
    ("sh_backward", np.dtype(np.float64)): "FdShBackwardF64",
}
_log = logging.getLogger(__name__)


class NativeBuildError(RuntimeError):
  """The native kernels could not be compiled or loaded."""


def _compiler() -> str | None:
  for name in (os.environ.get("CXX"), "g++", "c++", "clang++"):
    if name and shutil.which(name):
      return shutil.which(name)
  return None


@functools.lru_cache(maxsize=None)
def _compiler_version(cxx: str) -> str:
  """The first line of `cxx --version` (part of the cache key, and what `describe` names)."""
  try:
    lines = subprocess.run([cxx, "--version"], capture_output=True, text=True,
                           timeout=60).stdout.splitlines()
  except (OSError, subprocess.SubprocessError) as e:
    raise NativeBuildError(f"cannot run the C++ compiler {cxx}: {e}") from e
  return lines[0].strip() if lines else ""


def _cpu_signature() -> str:
  """What -march=native depends on: the CPU's model and flags."""
  try:
    text = pathlib.Path("/proc/cpuinfo").read_text()
    lines = [l for l in text.splitlines() if l.startswith(("flags", "model name", "Features"))]
    return "\n".join(sorted(set(lines)))
  except OSError:
    return platform.processor() or platform.machine()


def _cache_dir() -> pathlib.Path:
  root = os.environ.get("FD_JAX_CACHE_DIR") or os.path.join(
      os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "fd_jax")
  return pathlib.Path(root) / "native"


def build(verbose: bool = False, extra_flags: tuple[str, ...] = ()) -> pathlib.Path:
  """Compiles (once per source, flags, compiler, jax and its FFI headers, and CPU) and
  returns the library path; `extra_flags` are added to the compiler's (tests build a
  variant with -DFD_JAX_FAULT_INJECTION). Compiler warnings are logged.

  Raises NativeBuildError naming what is missing."""
  flags = (*_FLAGS, *extra_flags)
  cxx = _compiler()
  if cxx is None:
    raise NativeBuildError("no C++ compiler found (set CXX or install g++)")
  include = jax.ffi.include_dir()
  version = [_compiler_version(cxx)]
  headers = sorted(pathlib.Path(include, "xla", "ffi", "api").glob("*.h"))
  parts = sorted(SOURCE.parent.glob("native_*.h"))  # the source's own headers
  key = hashlib.sha256("\n".join([
      SOURCE.read_text(), *(h.read_text() for h in parts), " ".join(flags), cxx, *version,
      jax.__version__,
      *(h.read_text(errors="replace") for h in headers), _cpu_signature(),
      platform.machine()]).encode()).hexdigest()[:16]
  out_dir = _cache_dir() / key
  lib = out_dir / "libfd_jax_kernels.so"
  if lib.exists():
    return lib
  try:
    out_dir.mkdir(parents=True, exist_ok=True)
  except OSError as e:
    raise NativeBuildError(f"cannot create the kernel cache {out_dir}: {e} "
                           "(set FD_JAX_CACHE_DIR to a writable folder)") from e
  # Compile to a private name, then rename: concurrent builders never see a partial file.
  fd, tmp = tempfile.mkstemp(suffix=".so", dir=out_dir)
  os.close(fd)
  # -isystem: the FFI headers' own -Wextra warnings are not this source's.
  cmd = [cxx, *flags, "-isystem", str(include), str(SOURCE), "-o", tmp]
  if verbose:
    print(" ".join(cmd), file=sys.stderr)
  try:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
  except (OSError, subprocess.SubprocessError) as e:
    os.unlink(tmp)
    raise NativeBuildError(f"compiling {SOURCE.name} failed: {e}") from e
  if proc.returncode != 0:
    os.unlink(tmp)
    first = next((l for l in proc.stderr.splitlines() if "error" in l), proc.stderr[-300:])
    raise NativeBuildError(f"compiling {SOURCE.name} failed: {first.strip()}")
  if proc.stderr.strip():
    _log.warning("fd_jax: compiler warnings building %s:\n%s", SOURCE.name, proc.stderr.strip())
  os.replace(tmp, lib)
  return lib


@functools.lru_cache(maxsize=1)
def _load() -> ctypes.CDLL:
  """Builds, loads and registers the FFI targets (once per process)."""
  path = build()
  try:
    lib = ctypes.cdll.LoadLibrary(str(path))
    handlers = {symbol: getattr(lib, symbol) for symbol in _TARGETS.values()}
  except (OSError, AttributeError) as e:  # a damaged cache entry: delete it to rebuild
    raise NativeBuildError(f"cannot load {path}: {e} (delete it to rebuild)") from e
  for symbol, handler in handlers.items():
    jax.ffi.register_ffi_target(f"fd_jax_{symbol}", jax.ffi.pycapsule(handler), platform="cpu")
  return lib


def backend() -> str:
  """'native' or 'xla': the path a render traced now takes (module docstring)."""
  choice = os.environ.get("FD_JAX_KERNELS", "auto").strip().lower()
  if choice not in ("auto", "native", "xla"):
    raise UserError(f"FD_JAX_KERNELS must be auto, native or xla, got {choice!r}")
  if choice == "xla":
    return "xla"
  if choice == "auto" and jax.default_backend() != "cpu":
    return "xla"
  if choice == "native":
    if jax.default_backend() != "cpu":
      raise UserError("FD_JAX_KERNELS=native runs on the CPU only, but JAX's default backend "
                      f"is {jax.default_backend()}; use auto or xla")
    try:
      _load()
    except NativeBuildError as e:
      raise UserError(f"FD_JAX_KERNELS=native, but the native CPU kernels cannot be built: {e}; "
                      "use auto or xla") from e
    return "native"
  return "native" if available() else "xla"


def available() -> bool:
  """Whether the native kernels build and load here (warns once when they do not)."""
  return _unavailable_reason() is None


@functools.lru_cache(maxsize=1)
def _unavailable_reason() -> str | None:
  try:
    _load()
    return None
  except NativeBuildError as e:
    _log.warning("fd_jax: native CPU kernels unavailable (%s); using the XLA paths", e)
    return str(e)


def describe() -> dict:
  """Which path a render traced now takes, for logs, metrics and benchmark headers:
  {"path": "native", "compiler": first line of `$CXX --version`, "threads": N} or
  {"path": "xla", "reason": why (FD_JAX_KERNELS=xla, JAX not on the CPU, or the build
  error)}. Raises UserError as `backend()` does for a bad FD_JAX_KERNELS."""
  path = backend()
  if path == "native":
    return {"path": "native", "compiler": _compiler_version(_compiler()), "threads": _threads()}
  if os.environ.get("FD_JAX_KERNELS", "auto").strip().lower() == "xla":
    reason = "FD_JAX_KERNELS=xla"
  elif jax.default_backend() != "cpu":
    reason = f"JAX runs on {jax.default_backend()} (the native kernels are CPU-only)"
  else:
    reason = _unavailable_reason()
  return {"path": "xla", "reason": reason}


def summary(info: dict | None = None) -> str:
  """One line for `describe()`'s dict: 'native CPU kernels (g++ ..., 2 threads)' or
  'XLA paths (reason)'."""
  info = describe() if info is None else info
  if info["path"] == "native":
    return f"native CPU kernels ({info['compiler']}, {info['threads']} threads)"
  return f"XLA paths ({info['reason']})"


def _read_quota(directory: pathlib.Path) -> float | None:
  """CPUs the CPU quota files in `directory` allow (v2 `cpu.max` "quota period", v1
  `cpu.cfs_quota_us` and `cpu.cfs_period_us`); None when unset ("max", -1) or unreadable."""
  try:
    if (directory / "cpu.max").is_file():
      quota, period = (directory / "cpu.max").read_text().split()[:2]
      return None if quota == "max" else int(quota) / int(period)
    if (directory / "cpu.cfs_quota_us").is_file():
      quota = int((directory / "cpu.cfs_quota_us").read_text())
      period = int((directory / "cpu.cfs_period_us").read_text())
      return None if quota <= 0 else quota / period
  except (OSError, ValueError, ZeroDivisionError):
    pass
  return None


def _cgroup_cpu_limit() -> int | None:
  """The smallest CPU quota (rounded up to whole CPUs) over this process's cgroups and
  their ancestors, as /proc/self/cgroup names them under the cgroup mount; None when no
  quota is set. A cgroup path that is not under the mount (a container without its own
  cgroup namespace) falls back to the mount's root, which is then the container's."""
  root = pathlib.Path(_CGROUP_ROOT)
  try:
    lines = pathlib.Path(_PROC_CGROUP).read_text().splitlines()
  except OSError:
    return None
  dirs = []
  for line in lines:
    parts = line.split(":", 2)
    if len(parts) != 3:
      continue
    hierarchy, controllers, path = parts
    if hierarchy == "0" and not controllers:  # v2 (unified)
      mounts = [root, root / "unified"]
    elif "cpu" in controllers.split(","):  # v1: the cpu controller's own mount
      mounts = [root / controllers, root / "cpu", root / "cpu,cpuacct"]
    else:
      continue
    for mount in mounts:
      d = mount / path.lstrip("/")
      while True:
        dirs.append(d)
        if d == mount or mount not in d.parents:
          break
        d = d.parent
  quotas = [q for q in map(_read_quota, dict.fromkeys(dirs)) if q is not None]
  return max(1, math.ceil(min(quotas))) if quotas else None


def _threads() -> int:
  """The kernels' thread count (module docstring)."""
  env = os.environ.get("FD_JAX_NATIVE_THREADS", "").strip()
  if env:
    if not env.isdigit() or int(env) < 1:
      raise UserError(f"FD_JAX_NATIVE_THREADS must be a positive integer, got {env!r}")
    return int(env)
  try:
    cpus = max(1, len(os.sched_getaffinity(0)))
  except AttributeError:
    cpus = max(1, os.cpu_count() or 1)
  quota = _cgroup_cpu_limit()
  return cpus if quota is None else min(cpus, quota)


def _call(kind, dtype, out_shapes, *args, **attrs):
  _load()
  target = f"fd_jax_{_TARGETS[(kind, np.dtype(dtype))]}"
  # broadcast_all: under vmap every operand gets the batch dims; the kernel loops over them.
  return jax.ffi.ffi_call(target, out_shapes, vmap_method="broadcast_all")(
      *args, **{k: np.int64(v) for k, v in attrs.items()})


def bin_gaussians(t0, span, counts, z, *, ntx: int, n_tiles: int, tile_capacity: int,
                  max_intersections: int, max_visible: int | None):
  """gauss_idx [C, T], kept loads [T], overflow, intersections needed, longest list
  needed: what binning.bin_gaussians returns, from its `binning.tile_ranges` (t0, span, counts) and
  the camera depths z [N]."""
  z = jax.lax.stop_gradient(z)
  shapes = (jax.ShapeDtypeStruct((tile_capacity, n_tiles), jnp.int32),
            jax.ShapeDtypeStruct((n_tiles,), jnp.int32),
            jax.ShapeDtypeStruct((3,), jnp.int32))
  gauss_idx, loads, stats = _call(
      "bin", z.dtype, shapes, t0.astype(jnp.int32), span.astype(jnp.int32),
      counts.astype(jnp.int32), z, ntx=ntx, max_intersections=max_intersections,
      max_visible=max_visible or 0)
  return gauss_idx, loads, stats[0], stats[1], stats[2]


def forward(table, gauss_idx, pix, loads):
  """acc_rgb [T, P, 3], acc_z [T, P], t_final [T, P] (see compositing.forward_loop)."""
  n_tiles, n_pix = pix.shape[:2]
  dtype = table.dtype
  shapes = (jax.ShapeDtypeStruct((n_tiles, n_pix, 3), dtype),
            jax.ShapeDtypeStruct((n_tiles, n_pix), dtype),
            jax.ShapeDtypeStruct((n_tiles, n_pix), dtype))
  return _call("forward", dtype, shapes, table, gauss_idx.astype(jnp.int32), pix,
               loads.astype(jnp.int32), num_threads=_threads())


def backward(table, gauss_idx, pix, loads, outputs, cotangents):
  """The table's gradient [N + 1, 10] (see compositing.composite_bwd)."""
  dtype = table.dtype
  shape = jax.ShapeDtypeStruct(table.shape, dtype)
  return _call("backward", dtype, shape, table, gauss_idx.astype(jnp.int32), pix,
               loads.astype(jnp.int32), *outputs, *(c.astype(dtype) for c in cotangents),
               num_threads=_threads())


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def sh_to_color(degree: int, sh, dirs):
  """Colour [N, 3] = max(SH(dirs) + 0.5, 0) of coefficients sh [N, K, 3] (the first
  (degree + 1)^2 used) at directions dirs [N, 3]: `sh.sh_to_color`, natively.

  Raises ValueError unless 0 <= degree <= 3, K >= (degree + 1)^2 and dirs is [N, 3]."""
  sh_lib.check_coeffs(degree, sh)
  if dirs.shape != (sh.shape[0], 3):
    raise ValueError(f"SH directions of shape {dirs.shape} do not match coefficients of shape "
                     f"{sh.shape} (need [{sh.shape[0]}, 3])")
  return _sh_forward(degree, sh, dirs)


def _sh_forward(degree, sh, dirs):
  shape = jax.ShapeDtypeStruct(dirs.shape, sh.dtype)
  return _call("sh_forward", sh.dtype, shape, sh, dirs.astype(sh.dtype), degree=degree,
               num_threads=_threads())


def _sh_fwd(degree, sh, dirs):
  return _sh_forward(degree, sh, dirs), (sh, dirs)


def _sh_bwd(degree, res, g_rgb):
  sh, dirs = res
  shapes = (jax.ShapeDtypeStruct(sh.shape, sh.dtype), jax.ShapeDtypeStruct(dirs.shape, sh.dtype))
  g_sh, g_dirs = _call("sh_backward", sh.dtype, shapes, sh, dirs.astype(sh.dtype),
                       g_rgb.astype(sh.dtype), degree=degree, num_threads=_threads())
  return g_sh, g_dirs.astype(dirs.dtype)


sh_to_color.defvjp(_sh_fwd, _sh_bwd)


def main() -> int:
  """Builds the kernels ahead of time and prints the library's path (`make setup` runs
  it). Returns 1, with the reason on stderr, when a C++ compiler is there but the build
  fails (a broken build must not pass unnoticed); 0 with a note when there is no
  compiler (the XLA paths run)."""
  if _compiler() is None:
    print("fd_jax: no C++ compiler found (set CXX or install g++): the rasterizer will run "
          "its XLA paths", file=sys.stderr)
    return 0
  try:
    print(build(verbose=True))
  except NativeBuildError as e:
    print(f"fd_jax: native CPU kernels not built: {e}", file=sys.stderr)
    return 1
  return 0
