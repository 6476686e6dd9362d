"""The native CPU kernels (fd_jax.splatting.native) against the XLA paths they replace.

The rasterizer's own tests (reference images, finite-difference gradients, vmap, eager
autodiff) run with the default `auto` choice, i.e. through these kernels on the CPU;
here each kernel is compared with its XLA path on the same inputs, and the build and
backend choice are tested. Skipped, naming why, where the kernels cannot be built.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from rasterizer_test import edge_case_scene, random_scene

from fd_jax.splatting import binning
from fd_jax.splatting import compositing
from fd_jax.splatting import native
from fd_jax.splatting import rasterizer as rast
from fd_jax.splatting import sh as sh_lib

pytestmark = [
    pytest.mark.skipif(jax.default_backend() != "cpu", reason="CPU kernels; JAX runs on "
                       f"{jax.default_backend()}"),
    pytest.mark.skipif(jax.default_backend() == "cpu" and not native.available(),
                       reason="native kernels not buildable here (no C++ compiler?)"),
]

KEYS = ("means", "quats", "scales", "opacities", "colors", "viewmat", "K")


def _with(monkeypatch, backend, fn, *args):
  """fn(*args) traced with FD_JAX_KERNELS=backend."""
  monkeypatch.setenv("FD_JAX_KERNELS", backend)
  assert native.backend() == backend
  return fn(*args)


def _loss_and_grads(s, width, height, dtype, tile_size, sh_degree=None, **kw):
  args = [jnp.asarray(s[k], dtype) for k in KEYS]
  w = jnp.asarray(np.random.default_rng(1).uniform(0, 1, (height, width, 3)), dtype)
  cap = rast.plan_capacity(*args[:4], args[5], args[6], width=width, height=height,
                           tile_size=tile_size)
  kw = dict(dict(tile_capacity=cap.tile_capacity, max_intersections=cap.max_intersections), **kw)

  def loss(means, quats, scales, opacities, colors):
    out = rast.rasterize(means, quats, scales, opacities, colors, args[5], args[6],
                         width=width, height=height, tile_size=tile_size,
                         sh_degree=sh_degree, background=jnp.array([0.1, 0.2, 0.3], dtype),
                         **kw)
    value = jnp.sum(out.rgb * w) + 0.1 * jnp.sum(out.depth) + jnp.sum(out.alpha ** 2)
    return value, out

  return lambda: jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2, 3, 4), has_aux=True))(
      *args[:5])


@pytest.mark.parametrize("tile_size", [1, 4, 8, 16])
@pytest.mark.parametrize("sh_degree", [None, 3])
def test_native_render_and_gradients_match_xla(monkeypatch, tile_size, sh_degree):
  width, height = 53, 37
  s = random_scene(2, 400, width, height, sh_degree=sh_degree)
  run = _loss_and_grads(s, width, height, np.float32, tile_size, sh_degree)
  (lx, ox), gx = _with(monkeypatch, "xla", run)
  (ln, on), gn = _with(monkeypatch, "native", run)
  np.testing.assert_allclose(on.rgb, ox.rgb, atol=2e-6)
  np.testing.assert_allclose(on.alpha, ox.alpha, atol=2e-6)
  np.testing.assert_allclose(on.depth, ox.depth, rtol=1e-5, atol=1e-5)
  for name in ("overflow", "num_intersections", "max_tile_load"):
    assert int(getattr(on, name)) == int(getattr(ox, name)), name
  np.testing.assert_allclose(ln, lx, rtol=1e-5)
  for a, b in zip(gn, gx):
    scale = float(np.abs(b).max()) + 1e-12
    np.testing.assert_allclose(np.asarray(a) / scale, np.asarray(b) / scale, atol=5e-5)


def test_native_float64_matches_xla_to_rounding(monkeypatch):
  width, height = 41, 29
  with jax.enable_x64(True):
    s = edge_case_scene(width, height)
    run = _loss_and_grads(s, width, height, np.float64, 8)
    (lx, ox), gx = _with(monkeypatch, "xla", run)
    (ln, on), gn = _with(monkeypatch, "native", run)
    assert on.rgb.dtype == jnp.float64
    np.testing.assert_allclose(on.rgb, ox.rgb, atol=1e-12)
    np.testing.assert_allclose(on.depth, ox.depth, atol=1e-10)
    for a, b in zip(gn, gx):
      np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("capacity,overflows", [
    (dict(tile_capacity=512, max_intersections=65536), False),  # everything fits
    (dict(tile_capacity=8, max_intersections=65536), True),  # tiles overflow
    (dict(tile_capacity=512, max_intersections=2000), True),  # the intersection list does
    (dict(tile_capacity=64, max_intersections=8192, max_visible=700), True),  # a window's subset
    (dict(tile_capacity=16, max_intersections=3000, max_visible=500), True),  # all three
])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_native_binning_is_bit_identical(monkeypatch, capacity, overflows, dtype):
  width, height, tile = 61, 43, 4
  with jax.enable_x64(dtype == np.float64):
    s = random_scene(4, 1500, width, height)
    s["means"][::7, 2] = s["means"][3, 2]  # depth ties: index order must break them
    args = [jnp.asarray(s[k], dtype) for k in KEYS]
    proj = rast.project(*args[:4], args[5], args[6], width=width, height=height)
    cap = binning.round_up(capacity["tile_capacity"], compositing.UNROLL)
    binned = lambda: jax.jit(lambda p: binning.bin_gaussians(
        p, width, height, tile, capacity["max_intersections"], cap,
        capacity.get("max_visible")))(proj)
    want = _with(monkeypatch, "xla", binned)
    got = _with(monkeypatch, "native", binned)
  assert (int(want[2]) > 0) == overflows, int(want[2])  # each case overflows as built
  if capacity["max_intersections"] == 2000:  # the list's own overflow, not the tiles'
    assert int(want[3]) > capacity["max_intersections"] and int(want[4]) <= 512
  for name, a, b in zip(("gauss_idx", "loads", "overflow", "total", "max_load"), got, want):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)


def test_native_vmap_over_cameras_matches_xla(monkeypatch):
  # The optimiser renders a batch of frames with jax.vmap: the kernels take the batch.
  width, height = 32, 24
  s = random_scene(6, 300, width, height)
  args = [jnp.asarray(s[k], jnp.float32) for k in KEYS]
  views = jnp.stack([args[5], args[5].at[0, 3].add(0.2), args[5].at[1, 3].add(-0.1)])

  def render(means, viewmat):
    return rast.rasterize(means, *args[1:5], viewmat, args[6], width=width, height=height,
                          tile_capacity=256, max_intersections=16384).rgb

  def batch():
    rgb = jax.jit(jax.vmap(render, in_axes=(None, 0)))(args[0], views)
    grad = jax.jit(jax.grad(lambda m: jnp.sum(jax.vmap(render, in_axes=(None, 0))(m, views) ** 2)))
    return rgb, grad(args[0])

  rgb_x, g_x = _with(monkeypatch, "xla", batch)
  rgb_n, g_n = _with(monkeypatch, "native", batch)
  np.testing.assert_allclose(rgb_n, rgb_x, atol=2e-6)
  np.testing.assert_allclose(g_n, g_x, rtol=1e-4, atol=1e-4 * float(jnp.abs(g_x).max()))


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_native_sh_matches_xla(degree, dtype):
  rng = np.random.default_rng(degree)
  n = 1000
  with jax.enable_x64(dtype == np.float64):
    coeffs = jnp.asarray(0.4 * rng.normal(size=(n, 16, 3)), dtype)  # K = 16 > k for degree < 3
    dirs = jnp.asarray(rng.normal(size=(n, 3)) * rng.uniform(0.1, 10.0, (n, 1)), dtype)
    dirs = dirs.at[0].set(0.0)  # a Gaussian at the camera centre
    weight = jnp.asarray(rng.normal(size=(n, 3)), dtype)
    tol = dict(rtol=1e-12, atol=1e-12) if dtype == np.float64 else dict(rtol=2e-5, atol=2e-5)
    color = lambda f: jax.jit(lambda c, d: f(degree, c, d))(coeffs, dirs)
    np.testing.assert_allclose(color(native.sh_to_color), color(sh_lib.sh_to_color), **tol)
    grad = lambda f: jax.jit(jax.grad(lambda c, d: jnp.sum(f(degree, c, d) * weight), (0, 1)))
    got, want = grad(native.sh_to_color)(coeffs, dirs), grad(sh_lib.sh_to_color)(coeffs, dirs)
    for a, b in zip(got, want):
      np.testing.assert_allclose(a, b, **tol)
    assert float(jnp.abs(got[1][0]).max()) == 0.0  # no direction gradient at a zero direction


def test_sh_clamp_passes_half_the_gradient_at_zero_like_jnp_maximum():
  dc = np.float32(-1.7724538)  # float32(C0) * dc is exactly -0.5: the clamp's input is 0
  assert np.float32(sh_lib.C0) * dc == np.float32(-0.5)
  coeffs = jnp.zeros((1, 16, 3), jnp.float32).at[0, 0, 0].set(dc)
  dirs = jnp.array([[0.0, 0.0, 1.0]], jnp.float32)
  for f in (native.sh_to_color, sh_lib.sh_to_color):
    g = jax.grad(lambda c: jnp.sum(f(3, c, dirs)))(coeffs)
    assert float(g[0, 0, 0]) == pytest.approx(0.5 * sh_lib.C0, rel=1e-5)


def test_backend_choice(monkeypatch):
  monkeypatch.setenv("FD_JAX_KERNELS", "xla")
  assert native.backend() == "xla"
  monkeypatch.setenv("FD_JAX_KERNELS", "Native ")
  assert native.backend() == "native"
  monkeypatch.delenv("FD_JAX_KERNELS")
  assert native.backend() == ("native" if jax.default_backend() == "cpu" else "xla")
  monkeypatch.setenv("FD_JAX_KERNELS", "fast")
  with pytest.raises(ValueError, match="FD_JAX_KERNELS must be auto, native or xla"):
    native.backend()


def _tiny_source(monkeypatch, tmp_path):
  """Points native.SOURCE at a small valid C++ file: the build's caching and loading are
  the same code for any source, and this one compiles in a fraction of a second (the real
  kernels' ~20 s build is done once per session, and once more by `fault_build`)."""
  src = tmp_path / "native_kernels.cc"
  src.write_text('extern "C" int fd_jax_tiny_kernel(int x) { return x + 1; }\n')
  monkeypatch.setattr(native, "SOURCE", src)


def test_build_is_cached_and_reports_a_missing_compiler(monkeypatch, tmp_path):
  _tiny_source(monkeypatch, tmp_path)
  monkeypatch.setenv("FD_JAX_CACHE_DIR", str(tmp_path / "cache"))
  first = native.build()
  assert first.is_file() and first.stat().st_size > 0
  mtime = first.stat().st_mtime_ns
  assert native.build() == first and first.stat().st_mtime_ns == mtime  # not rebuilt
  assert [p.name for p in first.parent.iterdir()] == [first.name]  # no temporary left
  monkeypatch.setattr(native, "_compiler", lambda: None)
  with pytest.raises(native.NativeBuildError, match=r"no C\+\+ compiler found"):
    native.build()


def test_a_failed_compile_names_the_error_and_leaves_nothing(monkeypatch, tmp_path):
  bad = tmp_path / "native_kernels.cc"
  bad.write_text("this is not C++\n")
  monkeypatch.setattr(native, "SOURCE", bad)
  monkeypatch.setenv("FD_JAX_CACHE_DIR", str(tmp_path / "cache"))
  with pytest.raises(native.NativeBuildError, match="compiling native_kernels.cc failed: .*error"):
    native.build()
  leftovers = [p for p in (tmp_path / "cache").rglob("*") if p.is_file()]
  assert not leftovers


def test_thread_count_follows_the_environment(monkeypatch):
  monkeypatch.setenv("FD_JAX_NATIVE_THREADS", "1")
  assert native._threads() == 1  # pylint: disable=protected-access
  monkeypatch.delenv("FD_JAX_NATIVE_THREADS")
  quota = native._cgroup_cpu_limit()  # pylint: disable=protected-access
  assert native._threads() == min(len(os.sched_getaffinity(0)), quota or 1 << 30)  # pylint: disable=protected-access
  monkeypatch.setenv("FD_JAX_NATIVE_THREADS", "two")
  with pytest.raises(ValueError, match="FD_JAX_NATIVE_THREADS must be a positive integer"):
    native._threads()  # pylint: disable=protected-access


def test_native_gradients_are_the_same_bits_for_every_thread_count(monkeypatch):
  # Every gradient row is its slots' sums added in tile order, whatever the thread count
  # (bands of tiles; a row's later bands spill their sums, added after in band order):
  # 16 threads on 192 tiles is 64 bands, many Gaussians crossing bands.
  width, height = 64, 48
  s = random_scene(8, 3000, width, height, scale_range=(0.05, 0.4))
  run = _loss_and_grads(s, width, height, np.float32, 4)
  monkeypatch.setenv("FD_JAX_NATIVE_THREADS", "1")
  first = run()[1]
  for threads in ("2", "3", "16", "16"):
    monkeypatch.setenv("FD_JAX_NATIVE_THREADS", threads)
    for a, b in zip(run()[1], first):
      np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=f"{threads} threads")


def _tables(n_tiles=48, pixels=16, rows=301, slots=32, seed=0):
  """Compositing operands of a made-up scene (any values: the shape checks come first)."""
  rng = np.random.default_rng(seed)
  table = jnp.asarray(rng.uniform(0, 1, (rows, 10)), jnp.float32)
  idx = jnp.asarray(rng.integers(0, rows, (slots, n_tiles)), jnp.int32)
  pix = jnp.asarray(rng.uniform(0, 8, (n_tiles, pixels, 2)), jnp.float32)
  loads = jnp.asarray(rng.integers(0, slots, (n_tiles,)), jnp.int32)
  return table, idx, pix, loads


def _raises_kernel_error(match, fn, *args, **kw):
  with pytest.raises(jax.errors.JaxRuntimeError, match=match):
    jax.block_until_ready(fn(*args, **kw))


@pytest.mark.parametrize("degree, k, match", [
    (4, 25, r"fd_jax native SH colour: SH degree must be in 0\.\.3, got 4"),
    (2, 4, r"fd_jax native SH colour: sh has shape \[10, 4, 3\], expected \[\.\.\., N, K, 3\] "
     r"with K >= \(degree \+ 1\)\^2 = 9 for degree 2"),
])
def test_sh_kernel_checks_the_degree_and_the_coefficients(degree, k, match):
  sh, dirs = jnp.zeros((10, k, 3)), jnp.ones((10, 3))
  out = jax.ShapeDtypeStruct((10, 3), jnp.float32)
  _raises_kernel_error(match, native._call, "sh_forward", np.float32, out, sh, dirs,  # pylint: disable=protected-access
                       degree=degree, num_threads=1)
  with pytest.raises(ValueError, match="SH degree must be in 0..3|do not fit degree 2"):
    native.sh_to_color(degree, sh, dirs)  # the Python wrapper says so before tracing
  with pytest.raises(ValueError, match=r"SH directions of shape \(9, 3\) do not match"):
    native.sh_to_color(0, sh, dirs[:9])


def test_sh_backward_kernel_checks_its_gradient_shapes():
  sh, dirs = jnp.zeros((10, 16, 3)), jnp.ones((10, 3))
  shapes = (jax.ShapeDtypeStruct((10, 9, 3), jnp.float32), jax.ShapeDtypeStruct((10, 3), jnp.float32))
  _raises_kernel_error(r"SH colour backward: g_sh has shape \[10, 9, 3\], expected \[10, 16, 3\]",
                       native._call, "sh_backward", np.float32, shapes, sh, dirs,  # pylint: disable=protected-access
                       jnp.ones((10, 3)), degree=3, num_threads=1)


def test_compositing_kernels_check_every_list_size():
  table, idx, pix, loads = _tables()
  ok = native.forward(table, idx, pix, loads)
  jax.block_until_ready(ok)
  cases = [  # (operands, message)
      ((table[:, :9], idx, pix, loads), r"table has shape \[301, 9\], expected \[\.\.\., N \+ 1, 10\]"),
      ((table, idx, pix, loads[:47]), r"loads has shape \[47\], expected \[48\]"),
      ((table, idx[:, :47], pix, loads), r"pix has shape \[48, 16, 2\], expected \[47, 16, 2\]"),
      ((table, idx, pix[..., :1], loads), r"pix has shape \[48, 16, 1\], expected \[48\] \+ \[P, 2\]"),
      ((table, idx[None], pix, loads), r"gauss_idx has shape \[1, 32, 48\], expected \[\] \+ \[C, T\]"),
  ]
  for args, match in cases:
    shapes = tuple(jax.ShapeDtypeStruct(o.shape, o.dtype) for o in ok)
    _raises_kernel_error("fd_jax native composite forward: " + match, native._call, "forward",  # pylint: disable=protected-access
                         np.float32, shapes, *args, num_threads=1)
  cot = tuple(jnp.ones_like(o) for o in ok)
  _raises_kernel_error(r"composite backward: g_z has shape \[48, 15\], expected \[48, 16\]",
                       native.backward, table, idx, pix, loads, ok, (cot[0], cot[1][:, :15], cot[2]))


def test_binning_kernel_checks_every_list_size():
  n, tiles = 100, 48
  t0, span = jnp.zeros((n, 2), jnp.int32), jnp.ones((n, 2), jnp.int32)
  counts, z = jnp.ones((n,), jnp.int32), jnp.linspace(1.0, 2.0, n)
  good = dict(ntx=8, n_tiles=tiles, tile_capacity=128, max_intersections=1000, max_visible=None)
  assert int(native.bin_gaussians(t0, span, counts, z, **good)[1].sum()) == n  # all in tile 0
  _raises_kernel_error(r"fd_jax native binning: z has shape \[99\], expected \[100\]",
                       native.bin_gaussians, t0, span, counts, z[:99], **good)
  _raises_kernel_error(r"binning: span has shape \[100, 1\], expected \[100, 2\]",
                       native.bin_gaussians, t0, span[:, :1], counts, z, **good)
  _raises_kernel_error(r"binning: ntx = 7 tiles per row does not divide the 48 tiles",
                       native.bin_gaussians, t0, span, counts, z, **dict(good, ntx=7))


@pytest.fixture(scope="module")
def fault_build(tmp_path_factory):
  """A test build of the kernels (-DFD_JAX_FAULT_INJECTION: FD_JAX_NATIVE_FAULT=<where>
  throws there; -DFD_JAX_SCALAR_LANE_SUMS: the backward's lane sums lane by lane, as
  compilers without vector shuffles build them), compiled with the library's flags, -Wall
  -Wextra included; returns its compiler warnings and its targets' name prefix."""
  import ctypes  # pylint: disable=import-outside-toplevel
  import logging  # pylint: disable=import-outside-toplevel
  records = []
  handler = logging.Handler()
  handler.emit = records.append
  log = logging.getLogger(native.__name__)
  log.addHandler(handler)
  cache = os.environ.get("FD_JAX_CACHE_DIR")
  os.environ["FD_JAX_CACHE_DIR"] = str(tmp_path_factory.mktemp("fault_cache"))
  try:
    path = native.build(extra_flags=("-DFD_JAX_FAULT_INJECTION", "-DFD_JAX_SCALAR_LANE_SUMS"))
  finally:
    log.removeHandler(handler)
    if cache is None:
      os.environ.pop("FD_JAX_CACHE_DIR")
    else:
      os.environ["FD_JAX_CACHE_DIR"] = cache
  lib = ctypes.cdll.LoadLibrary(str(path))
  prefix = "fd_jax_fault_test_"
  for symbol in ("FdShForwardF32", "FdCompositeBackwardF32"):
    jax.ffi.register_ffi_target(prefix + symbol, jax.ffi.pycapsule(getattr(lib, symbol)),
                                platform="cpu")
  return [r.getMessage() for r in records], prefix


def test_the_kernels_compile_without_warnings_under_wall_wextra(fault_build):
  assert "-Wall" in native._FLAGS and "-Wextra" in native._FLAGS  # pylint: disable=protected-access
  warnings, _ = fault_build
  assert not warnings, warnings[0]


@pytest.mark.parametrize("fault, match", [
    ("alloc", r"RESOURCE_EXHAUSTED: fd_jax native SH colour: out of memory \(std::bad_alloc\)"),
    ("worker", r"INTERNAL: fd_jax native SH colour: injected failure in a worker thread"),
    ("unknown", r"fd_jax native SH colour: unknown C\+\+ exception"),
    ("spawn", None),  # no thread can start: the calling thread does all the work
])
def test_a_cpp_exception_in_a_kernel_is_a_python_error(monkeypatch, fault_build, fault, match):
  _, prefix = fault_build
  rng = np.random.default_rng(0)
  n = 40 * 1024  # 40 blocks of 1024 Gaussians: 4 threads
  sh = jnp.asarray(0.3 * rng.normal(size=(n, 4, 3)), jnp.float32)
  dirs = jnp.asarray(rng.normal(size=(n, 3)), jnp.float32)
  call = jax.ffi.ffi_call(prefix + "FdShForwardF32", jax.ShapeDtypeStruct((n, 3), jnp.float32))
  monkeypatch.setenv("FD_JAX_NATIVE_FAULT", fault)
  run = lambda: jax.block_until_ready(call(sh, dirs, degree=np.int64(1), num_threads=np.int64(4)))
  if match is None:
    np.testing.assert_allclose(run(), sh_lib.sh_to_color(1, sh, dirs), rtol=1e-5, atol=1e-6)
  else:
    with pytest.raises(jax.errors.JaxRuntimeError, match=match):
      run()
  monkeypatch.delenv("FD_JAX_NATIVE_FAULT")
  assert run().shape == (n, 3)  # the process and the kernel live on


def test_the_shuffled_lane_sums_are_the_scalar_trees_bits(fault_build):
  # The backward adds each slot's eight lanes as ((0 + 1) + (2 + 3)) + ((4 + 5) + (6 + 7)),
  # with vector shuffles where the compiler has them (this build) and lane by lane where
  # not (the test build): the same bits either way.
  _, prefix = fault_build
  table, idx, pix, loads = _tables(n_tiles=96, pixels=64, slots=48, seed=3)
  outputs = native.forward(table, idx, pix, loads)
  rng = np.random.default_rng(4)
  cot = tuple(jnp.asarray(rng.normal(size=o.shape), jnp.float32) for o in outputs)
  call = jax.ffi.ffi_call(prefix + "FdCompositeBackwardF32",
                          jax.ShapeDtypeStruct(table.shape, table.dtype))
  scalar = np.asarray(call(table, idx, pix, loads, *outputs, *cot, num_threads=np.int64(3)))
  shuffled = np.asarray(native.backward(table, idx, pix, loads, outputs, cot))
  assert np.count_nonzero(shuffled[:, :6]) > 1000  # geometry gradients, not only colours
  np.testing.assert_array_equal(shuffled, scalar)


def test_a_failing_backward_thread_is_a_python_error(monkeypatch, fault_build):
  _, prefix = fault_build
  table, idx, pix, loads = _tables(n_tiles=96)
  outputs = native.forward(table, idx, pix, loads)
  cot = tuple(jnp.ones_like(o) for o in outputs)
  call = jax.ffi.ffi_call(prefix + "FdCompositeBackwardF32",
                          jax.ShapeDtypeStruct(table.shape, table.dtype))
  monkeypatch.setenv("FD_JAX_NATIVE_FAULT", "worker")
  with pytest.raises(jax.errors.JaxRuntimeError,
                     match="fd_jax native composite backward: injected failure in a worker"):
    jax.block_until_ready(call(table, idx, pix, loads, *outputs, *cot, num_threads=np.int64(4)))


def _fake_cgroup(tmp_path, proc_lines, files):
  (tmp_path / "proc").write_text("".join(line + "\n" for line in proc_lines))
  for name, text in files.items():
    path = tmp_path / "cg" / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text + "\n")
  return str(tmp_path / "cg"), str(tmp_path / "proc")


@pytest.mark.parametrize("proc_lines, files, want", [
    (["0::/"], {"cpu.max": "150000 100000"}, 2),  # v2, a container's --cpus 1.5
    (["0::/"], {"cpu.max": "max 100000"}, None),  # v2, no quota
    (["0::/a/b"], {"a/cpu.max": "100000 100000", "a/b/cpu.max": "max 100000"}, 1),  # parent's
    (["0::/docker/abc"], {"cpu.max": "300000 100000"}, 3),  # no cgroup namespace: the root
    (["2:cpuacct:/", "1:cpu:/"], {"cpu/cpu.cfs_quota_us": "400000",
                                  "cpu/cpu.cfs_period_us": "100000"}, 4),  # v1
    (["4:cpu,cpuacct:/x"], {"cpu,cpuacct/x/cpu.cfs_quota_us": "-1",
                            "cpu,cpuacct/x/cpu.cfs_period_us": "100000"}, None),  # v1, unset
    (["0::/"], {"cpu.max": "garbage"}, None),  # unreadable: no quota
])
def test_cgroup_cpu_quota(monkeypatch, tmp_path, proc_lines, files, want):
  root, proc = _fake_cgroup(tmp_path, proc_lines, files)
  monkeypatch.setattr(native, "_CGROUP_ROOT", root)
  monkeypatch.setattr(native, "_PROC_CGROUP", proc)
  assert native._cgroup_cpu_limit() == want  # pylint: disable=protected-access


def test_thread_count_honours_the_cgroup_quota(monkeypatch, tmp_path):
  root, proc = _fake_cgroup(tmp_path, ["0::/"], {"cpu.max": "200000 100000"})
  monkeypatch.setattr(native, "_CGROUP_ROOT", root)
  monkeypatch.setattr(native, "_PROC_CGROUP", proc)
  monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(64)))
  monkeypatch.delenv("FD_JAX_NATIVE_THREADS", raising=False)
  assert native._threads() == 2  # pylint: disable=protected-access
  monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})
  assert native._threads() == 1  # pylint: disable=protected-access
  monkeypatch.setenv("FD_JAX_NATIVE_THREADS", "8")  # the environment overrides both
  assert native._threads() == 8  # pylint: disable=protected-access


def test_without_a_compiler_auto_renders_with_the_xla_paths_and_warns_once(tmp_path):
  # A fresh process with an empty cache and no compiler on PATH.
  import subprocess  # pylint: disable=import-outside-toplevel
  import sys  # pylint: disable=import-outside-toplevel
  code = """
import jax.numpy as jnp, numpy as np
import fd_jax
from fd_jax.splatting import binning
from fd_jax.splatting import compositing
from fd_jax.splatting import native
out = fd_jax.rasterize(jnp.array([[0.0, 0.0, 3.0]]), jnp.array([[1.0, 0, 0, 0]]),
                       jnp.full((1, 3), 0.3), jnp.array([0.8]), jnp.array([[1.0, 0.5, 0.2]]),
                       jnp.eye(4), jnp.array([[20.0, 0, 8], [0, 20.0, 8], [0, 0, 1]]),
                       width=16, height=16)
fd_jax.rasterize(jnp.array([[0.1, 0.0, 3.0]]), jnp.array([[1.0, 0, 0, 0]]),
                 jnp.full((1, 3), 0.3), jnp.array([0.8]), jnp.array([[1.0, 0.5, 0.2]]),
                 jnp.eye(4), jnp.array([[20.0, 0, 8], [0, 20.0, 8], [0, 0, 1]]),
                 width=16, height=16)
print(native.backend(), round(float(out.alpha.max()), 3))
"""
  env = dict(os.environ, PATH=str(tmp_path), FD_JAX_CACHE_DIR=str(tmp_path / "cache"))
  env.pop("CXX", None)
  env.pop("FD_JAX_KERNELS", None)
  proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                        cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  assert proc.returncode == 0, proc.stderr
  backend, alpha = proc.stdout.split()
  assert backend == "xla" and 0.7 < float(alpha) <= 0.8  # rendered: opacity 0.8 at the centre
  assert proc.stderr.count("native CPU kernels unavailable (no C++ compiler found") == 1


def test_insisting_on_native_without_a_compiler_is_a_one_line_user_error(monkeypatch, tmp_path):
  from fd_jax.errors import UserError  # pylint: disable=import-outside-toplevel
  monkeypatch.setenv("FD_JAX_KERNELS", "native")
  monkeypatch.setenv("FD_JAX_CACHE_DIR", str(tmp_path))
  monkeypatch.setattr(native, "_compiler", lambda: None)
  native._load.cache_clear()  # pylint: disable=protected-access
  try:
    with pytest.raises(UserError, match=r"FD_JAX_KERNELS=native, but the native CPU kernels "
                       r"cannot be built: no C\+\+ compiler found .*; use auto or xla"):
      native.backend()
  finally:
    monkeypatch.undo()
    native._load()  # pylint: disable=protected-access  (registered again from the cache)


def test_a_damaged_cached_library_is_a_clear_build_error(monkeypatch, tmp_path):
  _tiny_source(monkeypatch, tmp_path)
  monkeypatch.setenv("FD_JAX_CACHE_DIR", str(tmp_path / "cache"))
  lib = native.build()
  lib.write_bytes(b"not a shared object")
  native._load.cache_clear()  # pylint: disable=protected-access
  try:
    with pytest.raises(native.NativeBuildError, match="cannot load .*delete it to rebuild"):
      native._load()  # pylint: disable=protected-access
  finally:
    monkeypatch.undo()
    native._load.cache_clear()  # pylint: disable=protected-access
    native._load()  # pylint: disable=protected-access
