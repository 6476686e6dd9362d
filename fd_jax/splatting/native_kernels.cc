// The rasterizer's hot loops as XLA:CPU custom calls (XLA FFI): tile compositing and its
// VJP, binning, and the spherical-harmonics colour and its VJP. Built and loaded by
// fd_jax/splatting/native.py (see its docstring for when they run); each computes what an
// XLA path of fd_jax/splatting/rasterizer.py or sh.py computes, and
// tests/native_kernels_test.py compares them.
//
// Compositing: the same front-to-back rules and VJP as `rasterizer._forward_loop` and
// `rasterizer._backward_loop`, one tile at a time: a tile's per-pixel state
// (transmittance, running sums, the ten gradient sums) stays in registers / L1 across
// its Gaussian list instead of being written out between XLA fusions.
//
// Shapes (B: batch of vmapped renders, flattened leading dims; N + 1 table rows, row N
// an empty slot; C slots per tile; T tiles; P pixels per tile):
//   table [B, N + 1, 10] (mean x, y, conic a, b, c, opacity, r, g, b, z)
//   gauss_idx [B, C, T] int32, loads [B, T] int32, pix [B, T, P, 2] pixel centres
//   forward -> acc_rgb [B, T, P, 3], acc_z [B, T, P], t_final [B, T, P]
//   backward (+ those three, and their cotangents g_rgb, g_z, g_t) -> the table's
//     gradient [B, N + 1, 10] (every slot's sums added into the row it holds).
// The rules (skip q < 0 or alpha < 1/255, alpha = min(0.99, o exp(-q)), stop before
// the Gaussian that makes T (1 - alpha) <= 1e-4) and the gradient formulas are the
// rasterizer's, term for term.
//
// Threads: every kernel splits its work into items (tiles, Gaussian blocks, bands of
// tiles) that idle threads take in turn; a thread that cannot be started leaves its
// share to the others. The backward's gradient is the same bits for every thread count
// (see Backward). Errors: every handler checks its operands' shapes and attributes and
// turns any C++ exception (of any thread) into an ffi::Error, which JAX raises in
// Python with the message; nothing escapes to abort the process.

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <initializer_list>
#include <limits>
#include <mutex>
#include <new>
#include <stdexcept>
#include <string>
#include <system_error>
#include <thread>
#include <type_traits>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr int kLanes = 8;  // pixels per SIMD vector (GCC / Clang vector extensions)
constexpr int kAttrs = 10;
constexpr double kAlphaMin = 1.0 / 255.0;
constexpr double kAlphaMax = 0.99;
constexpr double kTMin = 1e-4;

typedef float F8 __attribute__((vector_size(4 * kLanes)));
typedef int32_t I8 __attribute__((vector_size(4 * kLanes)));
typedef double D8 __attribute__((vector_size(8 * kLanes)));
typedef int64_t L8 __attribute__((vector_size(8 * kLanes)));

template <typename R>
struct Simd;
template <>
struct Simd<float> {
  using V = F8;  // 8 pixels
  using M = I8;  // lane masks: -1 true, 0 false
};
template <>
struct Simd<double> {
  using V = D8;
  using M = L8;
};

// exp(x) for x <= 0, 8 lanes: Cephes' expf (range reduction by ln 2, degree-6
// polynomial, relative error ~1e-7).
inline F8 ExpNeg(F8 x) {
  const F8 lo = F8{} - 87.0f, zero = F8{};
  x = x < lo ? lo : x;
  x = x > zero ? zero : x;
  const F8 fx = x * 1.44269504088896341f;
  const I8 n = -__builtin_convertvector(0.5f - fx, I8);  // round(fx) for fx <= 0
  const F8 fn = __builtin_convertvector(n, F8);
  F8 r = x - fn * 0.693359375f;
  r = r + fn * 2.12194440e-4f;
  const F8 r2 = r * r;
  F8 y = F8{} + 1.9875691500e-4f;
  y = y * r + 1.3981999507e-3f;
  y = y * r + 8.3334519073e-3f;
  y = y * r + 4.1665795894e-2f;
  y = y * r + 1.6666665459e-1f;
  y = y * r + 5.0000001201e-1f;
  y = y * r2 + r + 1.0f;
  const I8 bits = (n + 127) << 23;
  return y * (F8)bits;  // a cast between vector types of one size keeps the bits: 2^n
}

// float64 (gradient checks): the library exp, lane by lane.
inline D8 ExpNeg(D8 x) {
  D8 y;
  for (int l = 0; l < kLanes; ++l) y[l] = std::exp(x[l]);
  return y;
}

template <typename V>
inline typename std::remove_reference<decltype(V{}[0])>::type Sum(V v) {
  auto s = v[0];
  for (int l = 1; l < kLanes; ++l) s += v[l];
  return s;
}

#ifdef FD_JAX_FAULT_INJECTION
// Test builds only (tests/native_kernels_test.py builds one with this macro defined):
// FD_JAX_NATIVE_FAULT=<where> makes the kernel throw at that point.
void MaybeFail(const char* where) {
  const char* want = std::getenv("FD_JAX_NATIVE_FAULT");
  if (want == nullptr || std::strcmp(want, where) != 0) return;
  if (std::strcmp(where, "alloc") == 0) throw std::bad_alloc();
  if (std::strcmp(where, "spawn") == 0)
    throw std::system_error(std::make_error_code(std::errc::resource_unavailable_try_again),
                            "injected: cannot start a thread");
  if (std::strcmp(where, "unknown") == 0) throw 42;  // not a std::exception
  throw std::runtime_error(std::string("injected failure in a ") + where + " thread");
}
#else
inline void MaybeFail(const char*) {}
#endif

// The threads ParallelFor uses for `items` items, at least `grain` items each.
inline int64_t ThreadsFor(int64_t items, int64_t threads, int64_t grain = 8) {
  return std::max<int64_t>(1, std::min<int64_t>(threads, items / grain));
}

// Runs fn(item) for item in [0, items) on ThreadsFor(items, threads, grain) threads, in
// chunks of consecutive items that go to whichever thread is free (so the results must
// not depend on which thread runs an item). A thread that cannot be started (e.g.
// std::system_error at a process's thread limit) leaves its chunks to the others; the
// first exception any thread throws stops the rest and is rethrown here after all
// threads have joined (an exception escaping a std::thread would abort the process).
template <typename F>
void ParallelFor(int64_t items, int64_t threads, F fn, int64_t grain = 8) {
  threads = ThreadsFor(items, threads, grain);
  if (threads == 1) {
    for (int64_t i = 0; i < items; ++i) fn(i);
    return;
  }
  const int64_t chunk = std::max<int64_t>(1, std::min<int64_t>(64, items / (threads * 16)));
  const int64_t chunks = (items + chunk - 1) / chunk;
  std::atomic<int64_t> next{0};
  std::atomic<bool> failed{false};
  std::exception_ptr error;
  std::mutex error_mutex;
  auto worker = [&](bool spawned) {
    try {
      if (spawned) MaybeFail("worker");
      for (int64_t c = next.fetch_add(1); c < chunks && !failed.load(std::memory_order_relaxed);
           c = next.fetch_add(1)) {
        for (int64_t i = c * chunk; i < std::min(items, (c + 1) * chunk); ++i) fn(i);
      }
    } catch (...) {
      std::lock_guard<std::mutex> lock(error_mutex);
      if (!error) error = std::current_exception();
      failed = true;
    }
  };
  std::vector<std::thread> pool;
  pool.reserve(threads - 1);
  for (int64_t t = 1; t < threads; ++t) {
    try {
      MaybeFail("spawn");
      pool.emplace_back(worker, true);
    } catch (const std::exception&) {
      break;  // the started threads and this one take the remaining chunks
    }
  }
  worker(false);
  for (auto& th : pool) th.join();
  if (error) std::rethrow_exception(error);
}

// Runs a handler's body, turning any C++ exception into an ffi::Error naming the kernel.
template <typename F>
ffi::Error Guarded(const char* kernel, F body) {
  try {
    MaybeFail("alloc");
    MaybeFail("unknown");
    return body();
  } catch (const std::bad_alloc&) {
    return ffi::Error(ffi::ErrorCode::kResourceExhausted,
                      std::string(kernel) + ": out of memory (std::bad_alloc)");
  } catch (const std::exception& e) {
    return ffi::Error::Internal(std::string(kernel) + ": " + e.what());
  } catch (...) {
    return ffi::Error(ffi::ErrorCode::kUnknown, std::string(kernel) + ": unknown C++ exception");
  }
}

// Operand shapes: checked against what the kernel reads, with the shapes in the message.
using Dims = std::vector<int64_t>;

template <typename S>
Dims DimsOf(const S& span) {
  return Dims(span.begin(), span.end());
}

std::string Str(const Dims& d) {
  std::string out = "[";
  for (size_t i = 0; i < d.size(); ++i) out += (i ? ", " : "") + std::to_string(d[i]);
  return out + "]";
}

Dims Cat(const Dims& batch, std::initializer_list<int64_t> tail) {
  Dims out = batch;
  out.insert(out.end(), tail.begin(), tail.end());
  return out;
}

int64_t Product(const Dims& d) {
  int64_t p = 1;
  for (const int64_t v : d) p *= v;
  return p;
}

// The leading dims of d before its last `tail` (d has at least `tail`).
Dims Batch(const Dims& d, size_t tail) { return Dims(d.begin(), d.end() - tail); }

ffi::Error BadShape(const char* kernel, const char* name, const Dims& got, const std::string& want) {
  return ffi::Error::InvalidArgument(std::string(kernel) + ": " + name + " has shape " + Str(got) +
                                     ", expected " + want);
}

// Error unless `got` equals `want`.
ffi::Error Expect(const char* kernel, const char* name, const Dims& got, const Dims& want,
                  const char* what) {
  if (got == want) return ffi::Error::Success();
  return BadShape(kernel, name, got, Str(want) + " (" + what + ")");
}

struct Geometry {
  int64_t batch, rows, slots, tiles, pixels;
};

// One tile's pixel state, in whole vectors; padding pixels start done.
template <typename R>
struct TileState {
  using V = typename Simd<R>::V;
  using M = typename Simd<R>::M;
  std::vector<V> px, py, trans, c0, c1, c2, cz, total, gr, gg, gb, gz;
  std::vector<M> done;
  int64_t chunks = 0;

  void Reset(int64_t pixels, const R* pix) {
    chunks = (pixels + kLanes - 1) / kLanes;
    for (auto* v : {&px, &py, &trans, &c0, &c1, &c2, &cz, &total, &gr, &gg, &gb, &gz})
      v->assign(chunks, V{});
    done.assign(chunks, M{});
    for (int64_t c = 0; c < chunks; ++c) trans[c] = V{} + R(1);
    for (int64_t p = 0; p < chunks * kLanes; ++p) {
      const bool real = p < pixels;
      px[p / kLanes][p % kLanes] = real ? pix[2 * p] : R(0);
      py[p / kLanes][p % kLanes] = real ? pix[2 * p + 1] : R(0);
      done[p / kLanes][p % kLanes] = real ? 0 : -1;
    }
  }

  bool AllDone() const {
    M all = done[0];
    for (int64_t c = 1; c < chunks; ++c) all &= done[c];
    for (int l = 0; l < kLanes; ++l)
      if (!all[l]) return false;
    return true;
  }
};

// The per-pixel terms of one (slot, chunk), shared by both passes.
template <typename R>
struct Terms {
  using V = typename Simd<R>::V;
  using M = typename Simd<R>::M;
  V dx, dy, gauss, raw, alpha, next_t, w;
  M use, stop;

  Terms(const R* a, V px, V py, V trans, M done) {
    dx = px - a[0];
    dy = py - a[1];
    const V q = R(0.5) * (a[2] * dx * dx + a[4] * dy * dy) + a[3] * dx * dy;
    gauss = ExpNeg(-q);
    raw = a[5] * gauss;
    const V amax = V{} + R(kAlphaMax);
    alpha = raw < amax ? raw : amax;
    const M contributes = (q >= R(0)) & (alpha >= R(kAlphaMin)) & ~done;
    next_t = trans * (R(1) - alpha);
    stop = contributes & (next_t <= R(kTMin));
    use = contributes & ~stop;
    w = use ? alpha * trans : V{};
  }
};

// The compositing's operands shared by both directions, and one tile's view of them.
template <typename R>
struct Lists {
  Geometry g;
  const R* table;        // [B, N + 1, 10]
  const int32_t* idx;    // [B, C, T]
  const int32_t* loads;  // [B, T]
  const R* pix;          // [B, T, P, 2]

  struct Tile {
    int64_t t, base, load;  // tile, its first pixel in [B * T * P], its list's length
    const R* table;
    const int32_t* ids;
  };

  // Tile `item` (of B * T): resets s to its pixels and returns its view.
  Tile Start(int64_t item, TileState<R>& s) const {
    const int64_t b = item / g.tiles, t = item % g.tiles;
    s.Reset(g.pixels, pix + item * g.pixels * 2);
    return Tile{t, item * g.pixels, std::min<int64_t>(loads[item], g.slots),
                table + b * g.rows * kAttrs, idx + b * g.slots * g.tiles};
  }

  // The attributes of slot k of the tile (row N, an empty slot, past its list).
  const R* Attr(const Tile& tile, int64_t k) const {
    const int64_t row = tile.ids[k * g.tiles + tile.t];
    return tile.table + std::min<int64_t>(std::max<int64_t>(row, 0), g.rows - 1) * kAttrs;
  }
};

template <typename R>
void ForwardTile(const Lists<R>& in, R* out_rgb, R* out_z, R* out_t, int64_t item,
                 TileState<R>& s) {
  const auto tile = in.Start(item, s);
  for (int64_t k = 0; k < tile.load; ++k) {
    const R* a = in.Attr(tile, k);
    for (int64_t c = 0; c < s.chunks; ++c) {
      const Terms<R> m(a, s.px[c], s.py[c], s.trans[c], s.done[c]);
      s.c0[c] += m.w * a[6];
      s.c1[c] += m.w * a[7];
      s.c2[c] += m.w * a[8];
      s.cz[c] += m.w * a[9];
      s.trans[c] = m.use ? m.next_t : s.trans[c];
      s.done[c] |= m.stop;
    }
    if ((k & 3) == 3 && s.AllDone()) break;
  }
  const int64_t base = tile.base, P = in.g.pixels;
  for (int64_t p = 0; p < P; ++p) {
    const int64_t c = p / kLanes, l = p % kLanes;
    out_rgb[3 * (base + p)] = s.c0[c][l];
    out_rgb[3 * (base + p) + 1] = s.c1[c][l];
    out_rgb[3 * (base + p) + 2] = s.c2[c][l];
    out_z[base + p] = s.cz[c][l];
    out_t[base + p] = s.trans[c][l];
  }
}

// One slot's ten gradient sums that its band does not add into the row itself (the row's
// first band does; see Backward).
template <typename R>
struct Spill {
  int64_t row;  // in [B * (N + 1)]
  R sums[kAttrs];
};

// Where a band's slot sums go: into the gradient row when the band is the row's first
// band (first_band null: one band, always), else onto the band's spill list.
template <typename R>
struct Sink {
  R* grads;                   // [B * (N + 1), 10]
  const int32_t* first_band;  // [B * (N + 1)] or null
  int32_t band;
  std::vector<Spill<R>>* spill;

  void Add(int64_t row, const R* sums) const {
    if (first_band == nullptr || first_band[row] == band) {
      R* g = grads + row * kAttrs;
      for (int j = 0; j < kAttrs; ++j) g[j] += sums[j];
      return;
    }
    spill->push_back(Spill<R>{row, {}});
    std::copy(sums, sums + kAttrs, spill->back().sums);
  }
};

template <typename R>
void BackwardTile(const Lists<R>& in, const R* acc_rgb, const R* acc_z, const R* t_final,
                  const R* g_rgb, const R* g_z, const R* g_t, const Sink<R>& sink,
                  int64_t item, TileState<R>& s) {
  using V = typename Simd<R>::V;
  const auto tile = in.Start(item, s);
  const int64_t base = tile.base, P = in.g.pixels;
  for (int64_t p = 0; p < P; ++p) {
    const int64_t i = base + p, c = p / kLanes, l = p % kLanes;
    s.gr[c][l] = g_rgb[3 * i];
    s.gg[c][l] = g_rgb[3 * i + 1];
    s.gb[c][l] = g_rgb[3 * i + 2];
    s.gz[c][l] = g_z[i];
    // L = sum_i w_i s_i + g_t T_final: the suffix behind slot i is total - prefix.
    s.total[c][l] = (g_rgb[3 * i] * acc_rgb[3 * i] + g_rgb[3 * i + 1] * acc_rgb[3 * i + 1] +
                     g_rgb[3 * i + 2] * acc_rgb[3 * i + 2]) +
                    g_z[i] * acc_z[i] + g_t[i] * t_final[i];
  }
  std::vector<V>& prefix = s.c0;
  for (int64_t k = 0; k < tile.load; ++k) {
    const R* a = in.Attr(tile, k);
    V acc[kAttrs] = {};  // the ten gradient sums, per lane
    for (int64_t c = 0; c < s.chunks; ++c) {
      const Terms<R> m(a, s.px[c], s.py[c], s.trans[c], s.done[c]);
      const V sv = (s.gr[c] * a[6] + s.gg[c] * a[7] + s.gb[c] * a[8]) + s.gz[c] * a[9];
      prefix[c] += m.w * sv;
      const V suffix = s.total[c] - prefix[c];
      const V g_alpha = m.use ? s.trans[c] * sv - suffix / (R(1) - m.alpha) : V{};
      const V g_raw = m.raw < R(kAlphaMax) ? g_alpha : V{};
      const V g_q = -g_raw * m.raw;
      acc[0] += -g_q * (a[2] * m.dx + a[3] * m.dy);  // d mean x
      acc[1] += -g_q * (a[4] * m.dy + a[3] * m.dx);  // d mean y
      acc[2] += R(0.5) * g_q * m.dx * m.dx;  // d conic a
      acc[3] += g_q * m.dx * m.dy;  // d conic b
      acc[4] += R(0.5) * g_q * m.dy * m.dy;  // d conic c
      acc[5] += g_raw * m.gauss;  // d opacity
      acc[6] += m.w * s.gr[c];  // d colour
      acc[7] += m.w * s.gg[c];
      acc[8] += m.w * s.gb[c];
      acc[9] += m.w * s.gz[c];  // d depth
      s.trans[c] = m.use ? m.next_t : s.trans[c];
      s.done[c] |= m.stop;
    }
    R sums[kAttrs];
    for (int j = 0; j < kAttrs; ++j) sums[j] = Sum(acc[j]);
    sink.Add((a - in.table) / kAttrs, sums);
    if ((k & 3) == 3 && s.AllDone()) break;
  }
}

// Checks the compositing operands (the shapes in the file's header) and reads their sizes.
template <ffi::DataType DT>
ffi::Error ReadLists(const char* kernel, const ffi::Buffer<DT>& table,
                     const ffi::Buffer<ffi::S32>& idx, const ffi::Buffer<DT>& pix,
                     const ffi::Buffer<ffi::S32>& loads, Lists<ffi::NativeType<DT>>* in) {
  const Dims td = DimsOf(table.dimensions()), id = DimsOf(idx.dimensions());
  const Dims pd = DimsOf(pix.dimensions()), ld = DimsOf(loads.dimensions());
  if (td.size() < 2 || td.back() != kAttrs || td[td.size() - 2] < 1)
    return BadShape(kernel, "table", td, "[..., N + 1, 10]");
  const Dims batch = Batch(td, 2);
  if (id.size() != batch.size() + 2)
    return BadShape(kernel, "gauss_idx", id, Str(Cat(batch, {})) + " + [C, T]");
  Geometry& g = in->g;
  g.rows = td[td.size() - 2];
  g.slots = id[id.size() - 2];
  g.tiles = id.back();
  if (auto e = Expect(kernel, "gauss_idx", id, Cat(batch, {g.slots, g.tiles}),
                      "the table's batch dims, then [C, T]");
      e.failure())
    return e;
  if (pd.size() != batch.size() + 3 || pd.back() != 2)
    return BadShape(kernel, "pix", pd, Str(Cat(batch, {g.tiles})) + " + [P, 2]");
  g.pixels = pd[pd.size() - 2];
  if (auto e = Expect(kernel, "pix", pd, Cat(batch, {g.tiles, g.pixels, 2}),
                      "[..., T, P, 2], T the tiles of gauss_idx");
      e.failure())
    return e;
  if (auto e = Expect(kernel, "loads", ld, Cat(batch, {g.tiles}),
                      "[..., T], T the tiles of gauss_idx");
      e.failure())
    return e;
  g.batch = Product(batch);
  in->table = table.typed_data();
  in->idx = idx.typed_data();
  in->loads = loads.typed_data();
  in->pix = pix.typed_data();
  return ffi::Error::Success();
}

// The per-pixel operands and results: [..., T, P, 3] (rgb) and [..., T, P] (z, T).
template <typename R>
ffi::Error CheckPixels(const char* kernel, const Lists<R>& in, const Dims& batch,
                       std::initializer_list<std::pair<const char*, Dims>> rgb,
                       std::initializer_list<std::pair<const char*, Dims>> scalar) {
  for (const auto& [name, dims] : rgb)
    if (auto e = Expect(kernel, name, dims, Cat(batch, {in.g.tiles, in.g.pixels, 3}),
                        "[..., T, P, 3]");
        e.failure())
      return e;
  for (const auto& [name, dims] : scalar)
    if (auto e = Expect(kernel, name, dims, Cat(batch, {in.g.tiles, in.g.pixels}),
                        "[..., T, P]");
        e.failure())
      return e;
  return ffi::Error::Success();
}

template <ffi::DataType DT>
ffi::Error Forward(ffi::Buffer<DT> table, ffi::Buffer<ffi::S32> idx, ffi::Buffer<DT> pix,
                   ffi::Buffer<ffi::S32> loads, ffi::ResultBuffer<DT> acc_rgb,
                   ffi::ResultBuffer<DT> acc_z, ffi::ResultBuffer<DT> t_final,
                   int64_t num_threads) {
  constexpr const char* kernel = "fd_jax native composite forward";
  return Guarded(kernel, [&]() -> ffi::Error {
    using R = ffi::NativeType<DT>;
    Lists<R> in;
    if (auto e = ReadLists(kernel, table, idx, pix, loads, &in); e.failure()) return e;
    const Dims batch = Batch(DimsOf(table.dimensions()), 2);
    if (auto e = CheckPixels(kernel, in, batch, {{"acc_rgb", DimsOf(acc_rgb->dimensions())}},
                             {{"acc_z", DimsOf(acc_z->dimensions())},
                              {"t_final", DimsOf(t_final->dimensions())}});
        e.failure())
      return e;
    R* rgb = acc_rgb->typed_data();
    R* z = acc_z->typed_data();
    R* tr = t_final->typed_data();
    ParallelFor(in.g.batch * in.g.tiles, num_threads, [&](int64_t item) {
      thread_local TileState<R> s;
      ForwardTile<R>(in, rgb, z, tr, item, s);
    });
    return ffi::Error::Success();
  });
}

// Bands of consecutive items (tiles) per idle thread in the backward: more bands balance
// a loaded machine better, fewer spill fewer slot sums (see Backward).
constexpr int64_t kBandsPerThread = 4;

// `count` contiguous ranges of the B * T items with about equal work (list length + 1):
// band i is [starts[i], starts[i + 1]).
template <typename R>
std::vector<int64_t> Bands(const Lists<R>& in, int64_t count) {
  const int64_t items = in.g.batch * in.g.tiles;
  auto work = [&](int64_t i) {
    return std::min<int64_t>(std::max<int64_t>(in.loads[i], 0), in.g.slots) + 1;
  };
  int64_t total = 0;
  for (int64_t i = 0; i < items; ++i) total += work(i);
  std::vector<int64_t> starts(count + 1, items);
  starts[0] = 0;
  int64_t done = 0, band = 1;
  for (int64_t i = 0; i < items && band < count; ++i) {
    done += work(i);
    while (band < count && done * count >= total * band) starts[band++] = i + 1;
  }
  return starts;
}

// The table's gradient, the same bits for every thread count: each row gets its slots'
// sums added one by one in item (tile) order, starting from +0, which is what one thread
// running the items in order computes. Threads take bands of consecutive items; a band
// adds a slot's sums into the row itself when it is the row's first band (the smallest
// band holding the row in any list; all of that band's slots of the row come before any
// other band's), and appends them to its spill list otherwise; after the bands the spill
// lists are added in band order. Memory: the output, one int32 per row (the first band)
// and the spilled slots (rows that cross a band boundary), whatever the thread count;
// until 2026-12-18 every thread had a zeroed copy of the whole gradient, summed serially.
template <ffi::DataType DT>
ffi::Error Backward(ffi::Buffer<DT> table, ffi::Buffer<ffi::S32> idx, ffi::Buffer<DT> pix,
                    ffi::Buffer<ffi::S32> loads, ffi::Buffer<DT> acc_rgb,
                    ffi::Buffer<DT> acc_z, ffi::Buffer<DT> t_final, ffi::Buffer<DT> g_rgb,
                    ffi::Buffer<DT> g_z, ffi::Buffer<DT> g_t, ffi::ResultBuffer<DT> grads,
                    int64_t num_threads) {
  constexpr const char* kernel = "fd_jax native composite backward";
  return Guarded(kernel, [&]() -> ffi::Error {
    using R = ffi::NativeType<DT>;
    Lists<R> in;
    if (auto e = ReadLists(kernel, table, idx, pix, loads, &in); e.failure()) return e;
    const Dims td = DimsOf(table.dimensions());
    const Dims batch = Batch(td, 2);
    if (auto e = CheckPixels(kernel, in, batch,
                             {{"acc_rgb", DimsOf(acc_rgb.dimensions())},
                              {"g_rgb", DimsOf(g_rgb.dimensions())}},
                             {{"acc_z", DimsOf(acc_z.dimensions())},
                              {"t_final", DimsOf(t_final.dimensions())},
                              {"g_z", DimsOf(g_z.dimensions())},
                              {"g_t", DimsOf(g_t.dimensions())}});
        e.failure())
      return e;
    if (auto e = Expect(kernel, "the gradient", DimsOf(grads->dimensions()), td, "the table's");
        e.failure())
      return e;
    const Geometry& g = in.g;
    const R *ar = acc_rgb.typed_data(), *az = acc_z.typed_data(), *at = t_final.typed_data();
    const R *gr = g_rgb.typed_data(), *gz = g_z.typed_data(), *gt = g_t.typed_data();
    R* out = grads->typed_data();
    const int64_t items = g.batch * g.tiles, rows = g.batch * g.rows;
    std::fill(out, out + rows * kAttrs, R(0));
    const int64_t threads = ThreadsFor(items, num_threads);
    const int64_t count = threads == 1 ? 1 : std::min<int64_t>(items, threads * kBandsPerThread);
    const std::vector<int64_t> starts = Bands(in, count);
    std::vector<int32_t> first;  // per row: its first band (count when in no list)
    if (count > 1) {
      first.assign(rows, static_cast<int32_t>(count));
      int32_t* f = first.data();
      ParallelFor(count, threads, [&](int64_t band) {
        const int32_t b32 = static_cast<int32_t>(band);
        for (int64_t item = starts[band]; item < starts[band + 1]; ++item) {
          const int64_t b = item / g.tiles, t = item % g.tiles;
          const int64_t load = std::min<int64_t>(std::max<int64_t>(in.loads[item], 0), g.slots);
          const int32_t* ids = in.idx + b * g.slots * g.tiles + t;
          for (int64_t k = 0; k < load; ++k) {
            const int64_t row = std::min<int64_t>(std::max<int64_t>(ids[k * g.tiles], 0), g.rows - 1);
            int32_t* slot = f + b * g.rows + row;
            int32_t cur = __atomic_load_n(slot, __ATOMIC_RELAXED);
            while (b32 < cur && !__atomic_compare_exchange_n(slot, &cur, b32, /*weak=*/true,
                                                             __ATOMIC_RELAXED, __ATOMIC_RELAXED)) {
            }
          }
        }
      }, /*grain=*/1);
    }
    std::vector<std::vector<Spill<R>>> spills(count);
    ParallelFor(count, threads, [&](int64_t band) {
      thread_local TileState<R> s;
      const Sink<R> sink{out, count > 1 ? first.data() : nullptr, static_cast<int32_t>(band),
                         &spills[band]};
      for (int64_t item = starts[band]; item < starts[band + 1]; ++item)
        BackwardTile<R>(in, ar, az, at, gr, gz, gt, sink, item, s);
    }, /*grain=*/1);
    for (const auto& list : spills)
      for (const Spill<R>& e : list) {
        R* row = out + e.row * kAttrs;
        for (int j = 0; j < kAttrs; ++j) row[j] += e.sums[j];
      }
    return ffi::Error::Success();
  });
}

// ---------------------------------------------------------------------------------
// Binning: the sorted per-tile lists of rasterizer._bin, by counting instead of sorting
// intersections. Gaussians are ordered by depth once (stable: ties keep index order),
// then each drops its kept tiles into the tiles' lists in that order, so every list is
// sorted by (depth rank) as the XLA path's (tile, rank) key sort leaves it.
//   t0 [B, N, 2], span [B, N, 2], counts [B, N] int32 (rasterizer._tile_ranges), z [B, N]
//   -> gauss_idx [B, C, T] int32 (N marks an empty slot), kept loads [B, T] int32,
//      stats [B, 3] int32: overflow, intersections needed, longest list needed.

inline uint32_t OrderKey(float z) {
  uint32_t bits;
  std::memcpy(&bits, &z, sizeof(bits));
  return (bits & 0x80000000u) ? ~bits : (bits | 0x80000000u);
}

// Stable order of `ids` by z: LSD radix sort on 32-bit keys (float32), stable_sort else.
void DepthOrder(const float* z, std::vector<int32_t>& ids) {
  const size_t n = ids.size();
  std::vector<uint32_t> key(n), key2(n);
  std::vector<int32_t> ids2(n);
  for (size_t i = 0; i < n; ++i) key[i] = OrderKey(z[ids[i]]);
  constexpr int kBits = 11, kBuckets = 1 << kBits;
  for (int shift = 0; shift < 32; shift += kBits) {
    std::vector<uint32_t> count(kBuckets + 1, 0);
    for (size_t i = 0; i < n; ++i) ++count[((key[i] >> shift) & (kBuckets - 1)) + 1];
    for (int b = 0; b < kBuckets; ++b) count[b + 1] += count[b];
    for (size_t i = 0; i < n; ++i) {
      const uint32_t dst = count[(key[i] >> shift) & (kBuckets - 1)]++;
      key2[dst] = key[i];
      ids2[dst] = ids[i];
    }
    key.swap(key2);
    ids.swap(ids2);
  }
}

void DepthOrder(const double* z, std::vector<int32_t>& ids) {
  std::stable_sort(ids.begin(), ids.end(), [z](int32_t a, int32_t b) { return z[a] < z[b]; });
}

template <typename R>
void BinOne(const int32_t* t0, const int32_t* span, const int32_t* counts, const R* z,
            int64_t n, int64_t ntx, int64_t tiles, int64_t slots, int64_t max_intersections,
            int64_t max_visible, int32_t* gauss_idx, int32_t* loads, int32_t* stats) {
  // Which intersections enter: those of the first max_visible Gaussians that touch the
  // image, in index order, and of those the first max_intersections.
  std::vector<int32_t> keep(n, 0);
  std::vector<int32_t> ids;
  ids.reserve(n);
  int64_t total = 0, kept = 0, visible = 0;
  for (int64_t i = 0; i < n; ++i) {
    const int64_t c = counts[i];
    if (c <= 0) continue;
    total += c;
    if (max_visible > 0 && visible >= max_visible) continue;
    ++visible;
    keep[i] = static_cast<int32_t>(std::max<int64_t>(0, std::min(c, max_intersections - kept)));
    kept += c;
    if (keep[i] > 0) ids.push_back(static_cast<int32_t>(i));
  }
  DepthOrder(z, ids);
  std::fill(gauss_idx, gauss_idx + slots * tiles, static_cast<int32_t>(n));
  std::vector<int32_t> load(tiles, 0);
  for (const int32_t i : ids) {
    const int64_t x0 = t0[2 * i], y0 = t0[2 * i + 1];
    const int64_t wx = std::max<int32_t>(span[2 * i], 1);
    for (int64_t local = 0; local < keep[i]; ++local) {
      const int64_t tile = (y0 + local / wx) * ntx + x0 + local % wx;
      if (tile < 0 || tile >= tiles) continue;  // cannot happen for in-range tile boxes
      const int32_t l = load[tile]++;
      if (l < slots) gauss_idx[l * tiles + tile] = i;
    }
  }
  int64_t dropped = 0, longest = 0;
  for (int64_t t = 0; t < tiles; ++t) {
    dropped += std::max<int64_t>(load[t] - slots, 0);
    longest = std::max<int64_t>(longest, load[t]);
    loads[t] = static_cast<int32_t>(std::min<int64_t>(load[t], slots));
  }
  const int64_t overflow = dropped + std::max<int64_t>(kept - max_intersections, 0) + (total - kept);
  stats[0] = static_cast<int32_t>(overflow);
  stats[1] = static_cast<int32_t>(total);
  stats[2] = static_cast<int32_t>(longest);
}

template <ffi::DataType DT>
ffi::Error Bin(ffi::Buffer<ffi::S32> t0, ffi::Buffer<ffi::S32> span,
               ffi::Buffer<ffi::S32> counts, ffi::Buffer<DT> z,
               ffi::ResultBuffer<ffi::S32> gauss_idx, ffi::ResultBuffer<ffi::S32> loads,
               ffi::ResultBuffer<ffi::S32> stats, int64_t ntx, int64_t max_intersections,
               int64_t max_visible) {
  constexpr const char* kernel = "fd_jax native binning";
  return Guarded(kernel, [&]() -> ffi::Error {
    const Dims cd = DimsOf(counts.dimensions()), id = DimsOf(gauss_idx->dimensions());
    if (cd.empty()) return BadShape(kernel, "counts", cd, "[..., N]");
    const Dims batch = Batch(cd, 1);
    const int64_t n = cd.back();
    if (n > std::numeric_limits<int32_t>::max())
      return ffi::Error::InvalidArgument(std::string(kernel) + ": " + std::to_string(n) +
                                         " Gaussians, at most 2^31 - 1 fit int32 lists");
    for (const auto& [name, dims] : {std::pair{"t0", DimsOf(t0.dimensions())},
                                     std::pair{"span", DimsOf(span.dimensions())}})
      if (auto e = Expect(kernel, name, dims, Cat(batch, {n, 2}), "[..., N, 2], N of counts");
          e.failure())
        return e;
    if (auto e = Expect(kernel, "z", DimsOf(z.dimensions()), cd, "[..., N], as counts");
        e.failure())
      return e;
    if (id.size() != batch.size() + 2)
      return BadShape(kernel, "gauss_idx", id, Str(batch) + " + [C, T]");
    const int64_t slots = id[id.size() - 2], tiles = id.back();
    if (auto e = Expect(kernel, "loads", DimsOf(loads->dimensions()), Cat(batch, {tiles}),
                        "[..., T], T of gauss_idx");
        e.failure())
      return e;
    if (auto e = Expect(kernel, "stats", DimsOf(stats->dimensions()), Cat(batch, {3}), "[..., 3]");
        e.failure())
      return e;
    if (ntx < 1 || tiles % ntx != 0)
      return ffi::Error::InvalidArgument(std::string(kernel) + ": ntx = " + std::to_string(ntx) +
                                         " tiles per row does not divide the " +
                                         std::to_string(tiles) + " tiles of gauss_idx");
    if (max_intersections < 0 || max_visible < 0)
      return ffi::Error::InvalidArgument(std::string(kernel) +
                                         ": max_intersections and max_visible must be >= 0");
    for (int64_t b = 0; b < Product(batch); ++b) {
      BinOne(t0.typed_data() + 2 * n * b, span.typed_data() + 2 * n * b,
             counts.typed_data() + n * b, z.typed_data() + n * b, n, ntx, tiles, slots,
             max_intersections, max_visible, gauss_idx->typed_data() + slots * tiles * b,
             loads->typed_data() + tiles * b, stats->typed_data() + 3 * b);
    }
    return ffi::Error::Success();
  });
}

// ---------------------------------------------------------------------------------
// Spherical harmonics colour (fd_jax.splatting.sh.sh_to_color) and its VJP.
//   sh [B, N, K, 3] (the first (degree + 1)^2 of K used), dirs [B, N, 3] (any length)
//   forward -> rgb [B, N, 3] = max(SH(dir / |dir|) + 0.5, 0)
//   backward (+ g_rgb [B, N, 3]) -> g_sh [B, N, K, 3], g_dirs [B, N, 3]
// A zero direction (|dir|^2 <= 1e-24) uses (0, 0, 1) and gets no direction gradient;
// at pre-clamp value exactly 0 the clamp passes half the gradient (jnp.maximum's rule).

constexpr double kC0 = 0.28209479177387814, kC1 = 0.4886025119029199;
constexpr double kC2[5] = {1.0925484305920792, -1.0925484305920792, 0.31539156525252005,
                           -1.0925484305920792, 0.5462742152960396};
constexpr double kC3[7] = {-0.5900435899266435, 2.890611442640554, -0.4570457994644658,
                           0.3731763325901154, -0.4570457994644658, 1.445305721320277,
                           -0.5900435899266435};

template <typename R>
struct Unit {
  R x, y, z, inv;
  bool ok;
  explicit Unit(const R* d) {
    const R n2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    ok = n2 > R(1e-24);
    inv = ok ? R(1) / std::sqrt(n2) : R(1);
    x = ok ? d[0] * inv : R(0);
    y = ok ? d[1] * inv : R(0);
    z = ok ? d[2] * inv : R(1);
  }
};

template <typename R>
void Basis(int degree, const Unit<R>& u, R* b) {
  const R x = u.x, y = u.y, z = u.z;
  b[0] = R(kC0);
  if (degree < 1) return;
  b[1] = R(-kC1) * y;
  b[2] = R(kC1) * z;
  b[3] = R(-kC1) * x;
  if (degree < 2) return;
  const R xx = x * x, yy = y * y, zz = z * z, xy = x * y, yz = y * z, xz = x * z;
  b[4] = R(kC2[0]) * xy;
  b[5] = R(kC2[1]) * yz;
  b[6] = R(kC2[2]) * (R(2) * zz - xx - yy);
  b[7] = R(kC2[3]) * xz;
  b[8] = R(kC2[4]) * (xx - yy);
  if (degree < 3) return;
  b[9] = R(kC3[0]) * y * (R(3) * xx - yy);
  b[10] = R(kC3[1]) * xy * z;
  b[11] = R(kC3[2]) * y * (R(4) * zz - xx - yy);
  b[12] = R(kC3[3]) * z * (R(2) * zz - R(3) * xx - R(3) * yy);
  b[13] = R(kC3[4]) * x * (R(4) * zz - xx - yy);
  b[14] = R(kC3[5]) * z * (xx - yy);
  b[15] = R(kC3[6]) * x * (xx - R(3) * yy);
}

// g[0..2] = sum_k gb[k] d b_k / d(x, y, z) at the unit direction u.
template <typename R>
void BasisGrad(int degree, const Unit<R>& u, const R* gb, R* g) {
  const R x = u.x, y = u.y, z = u.z;
  R gx = 0, gy = 0, gz = 0;
  if (degree >= 1) {
    gy += R(-kC1) * gb[1];
    gz += R(kC1) * gb[2];
    gx += R(-kC1) * gb[3];
  }
  if (degree >= 2) {
    gx += R(kC2[0]) * y * gb[4];
    gy += R(kC2[0]) * x * gb[4];
    gy += R(kC2[1]) * z * gb[5];
    gz += R(kC2[1]) * y * gb[5];
    gx += R(-2 * kC2[2]) * x * gb[6];
    gy += R(-2 * kC2[2]) * y * gb[6];
    gz += R(4 * kC2[2]) * z * gb[6];
    gx += R(kC2[3]) * z * gb[7];
    gz += R(kC2[3]) * x * gb[7];
    gx += R(2 * kC2[4]) * x * gb[8];
    gy += R(-2 * kC2[4]) * y * gb[8];
  }
  if (degree >= 3) {
    const R xx = x * x, yy = y * y, zz = z * z;
    gx += R(6 * kC3[0]) * x * y * gb[9];
    gy += R(3 * kC3[0]) * (xx - yy) * gb[9];
    gx += R(kC3[1]) * y * z * gb[10];
    gy += R(kC3[1]) * x * z * gb[10];
    gz += R(kC3[1]) * x * y * gb[10];
    gx += R(-2 * kC3[2]) * x * y * gb[11];
    gy += R(kC3[2]) * (R(4) * zz - xx - R(3) * yy) * gb[11];
    gz += R(8 * kC3[2]) * y * z * gb[11];
    gx += R(-6 * kC3[3]) * x * z * gb[12];
    gy += R(-6 * kC3[3]) * y * z * gb[12];
    gz += R(kC3[3]) * (R(6) * zz - R(3) * xx - R(3) * yy) * gb[12];
    gx += R(kC3[4]) * (R(4) * zz - R(3) * xx - yy) * gb[13];
    gy += R(-2 * kC3[4]) * x * y * gb[13];
    gz += R(8 * kC3[4]) * x * z * gb[13];
    gx += R(2 * kC3[5]) * x * z * gb[14];
    gy += R(-2 * kC3[5]) * y * z * gb[14];
    gz += R(kC3[5]) * (xx - yy) * gb[14];
    gx += R(3 * kC3[6]) * (xx - yy) * gb[15];
    gy += R(-6 * kC3[6]) * x * y * gb[15];
  }
  g[0] = gx;
  g[1] = gy;
  g[2] = gz;
}

// The basis b [16] at u and the colour before its clamp, pre [3] = SH + 0.5.
template <typename R>
void ShPreClamp(int degree, const R* sh, const Unit<R>& u, R* b, R* pre) {
  Basis(degree, u, b);
  R acc[3] = {0, 0, 0};
  for (int k = 0; k < (degree + 1) * (degree + 1); ++k)
    for (int c = 0; c < 3; ++c) acc[c] += b[k] * sh[3 * k + c];
  for (int c = 0; c < 3; ++c) pre[c] = acc[c] + R(0.5);
}

template <typename R>
void ShForwardOne(int degree, const R* sh, const R* dir, R* rgb) {
  R b[16], pre[3];
  ShPreClamp(degree, sh, Unit<R>(dir), b, pre);
  for (int c = 0; c < 3; ++c) rgb[c] = std::max(pre[c], R(0));
}

template <typename R>
void ShBackwardOne(int degree, int64_t k_total, const R* sh, const R* dir, const R* g,
                   R* g_sh, R* g_dir) {
  const int kk = (degree + 1) * (degree + 1);
  const Unit<R> u(dir);
  R b[16], pre[3], gp[3];
  ShPreClamp(degree, sh, u, b, pre);
  for (int c = 0; c < 3; ++c)
    gp[c] = pre[c] > R(0) ? g[c] : (pre[c] == R(0) ? R(0.5) * g[c] : R(0));
  R gb[16];
  for (int k = 0; k < kk; ++k) {
    gb[k] = R(0);
    for (int c = 0; c < 3; ++c) {
      g_sh[3 * k + c] = b[k] * gp[c];
      gb[k] += sh[3 * k + c] * gp[c];
    }
  }
  for (int64_t j = 3 * kk; j < 3 * k_total; ++j) g_sh[j] = R(0);
  if (degree == 0 || !u.ok) {
    g_dir[0] = g_dir[1] = g_dir[2] = R(0);
    return;
  }
  R gu[3];
  BasisGrad(degree, u, gb, gu);
  // d (d / |d|) / d d = (I - u u^T) / |d|.
  const R dot = u.x * gu[0] + u.y * gu[1] + u.z * gu[2];
  g_dir[0] = u.inv * (gu[0] - u.x * dot);
  g_dir[1] = u.inv * (gu[1] - u.y * dot);
  g_dir[2] = u.inv * (gu[2] - u.z * dot);
}

constexpr int64_t kShBlock = 1024;  // Gaussians per parallel work item

// Checks the SH operands: sh [..., N, K, 3] with K >= (degree + 1)^2, degree 0..3, and
// each of `same` ([..., N, 3] arrays: dirs, rgb, ...) of sh's batch dims and N.
ffi::Error CheckSh(const char* kernel, const Dims& sd, int64_t degree,
                   std::initializer_list<std::pair<const char*, Dims>> same) {
  if (degree < 0 || degree > 3)
    return ffi::Error::InvalidArgument(std::string(kernel) + ": SH degree must be in 0..3, got " +
                                       std::to_string(degree));
  const int64_t need = (degree + 1) * (degree + 1);
  if (sd.size() < 3 || sd.back() != 3 || sd[sd.size() - 2] < need)
    return BadShape(kernel, "sh", sd, "[..., N, K, 3] with K >= (degree + 1)^2 = " +
                                          std::to_string(need) + " for degree " +
                                          std::to_string(degree));
  const Dims want = Cat(Batch(sd, 2), {3});
  for (const auto& [name, dims] : same)
    if (auto e = Expect(kernel, name, dims, want, "[..., N, 3], N of sh"); e.failure()) return e;
  return ffi::Error::Success();
}

template <ffi::DataType DT>
ffi::Error ShForward(ffi::Buffer<DT> sh, ffi::Buffer<DT> dirs, ffi::ResultBuffer<DT> rgb,
                     int64_t degree, int64_t num_threads) {
  constexpr const char* kernel = "fd_jax native SH colour";
  return Guarded(kernel, [&]() -> ffi::Error {
    const Dims sd = DimsOf(sh.dimensions());
    if (auto e = CheckSh(kernel, sd, degree, {{"dirs", DimsOf(dirs.dimensions())},
                                              {"rgb", DimsOf(rgb->dimensions())}});
        e.failure())
      return e;
    const int64_t k_total = sd[sd.size() - 2];
    const int64_t n = static_cast<int64_t>(dirs.element_count()) / 3;  // batch x N
    const auto* s = sh.typed_data();
    const auto* d = dirs.typed_data();
    auto* out = rgb->typed_data();
    ParallelFor((n + kShBlock - 1) / kShBlock, num_threads, [&](int64_t blk) {
      for (int64_t i = blk * kShBlock; i < std::min(n, (blk + 1) * kShBlock); ++i)
        ShForwardOne(static_cast<int>(degree), s + i * k_total * 3, d + 3 * i, out + 3 * i);
    });
    return ffi::Error::Success();
  });
}

template <ffi::DataType DT>
ffi::Error ShBackward(ffi::Buffer<DT> sh, ffi::Buffer<DT> dirs, ffi::Buffer<DT> g_rgb,
                      ffi::ResultBuffer<DT> g_sh, ffi::ResultBuffer<DT> g_dirs,
                      int64_t degree, int64_t num_threads) {
  constexpr const char* kernel = "fd_jax native SH colour backward";
  return Guarded(kernel, [&]() -> ffi::Error {
    const Dims sd = DimsOf(sh.dimensions());
    if (auto e = CheckSh(kernel, sd, degree, {{"dirs", DimsOf(dirs.dimensions())},
                                              {"g_rgb", DimsOf(g_rgb.dimensions())},
                                              {"g_dirs", DimsOf(g_dirs->dimensions())}});
        e.failure())
      return e;
    if (auto e = Expect(kernel, "g_sh", DimsOf(g_sh->dimensions()), sd, "sh's"); e.failure())
      return e;
    const int64_t k_total = sd[sd.size() - 2];
    const int64_t n = static_cast<int64_t>(dirs.element_count()) / 3;
    const auto* s = sh.typed_data();
    const auto* d = dirs.typed_data();
    const auto* g = g_rgb.typed_data();
    auto* gs = g_sh->typed_data();
    auto* gd = g_dirs->typed_data();
    ParallelFor((n + kShBlock - 1) / kShBlock, num_threads, [&](int64_t blk) {
      for (int64_t i = blk * kShBlock; i < std::min(n, (blk + 1) * kShBlock); ++i)
        ShBackwardOne(static_cast<int>(degree), k_total, s + i * k_total * 3, d + 3 * i,
                      g + 3 * i, gs + i * k_total * 3, gd + 3 * i);
    });
    return ffi::Error::Success();
  });
}

}  // namespace

// The compositing's operands (Lists): table, gauss_idx, pix, loads.
#define FD_LISTS_ARGS(DT)                                                       \
  .Arg<ffi::Buffer<DT>>()                                                       \
      .Arg<ffi::Buffer<ffi::S32>>()                                             \
      .Arg<ffi::Buffer<DT>>()                                                   \
      .Arg<ffi::Buffer<ffi::S32>>()

#define FD_FORWARD_BINDING(DT)                                                  \
  ffi::Ffi::Bind() FD_LISTS_ARGS(DT)                                            \
      .Ret<ffi::Buffer<DT>>()                                                   \
      .Ret<ffi::Buffer<DT>>()                                                   \
      .Ret<ffi::Buffer<DT>>()                                                   \
      .Attr<int64_t>("num_threads")

// + acc_rgb, acc_z, t_final and their cotangents.
#define FD_BACKWARD_BINDING(DT)                                                 \
  ffi::Ffi::Bind() FD_LISTS_ARGS(DT)                                            \
      .Arg<ffi::Buffer<DT>>()                                                   \
      .Arg<ffi::Buffer<DT>>()                                                   \
      .Arg<ffi::Buffer<DT>>()                                                   \
      .Arg<ffi::Buffer<DT>>()                                                   \
      .Arg<ffi::Buffer<DT>>()                                                   \
      .Arg<ffi::Buffer<DT>>()                                                   \
      .Ret<ffi::Buffer<DT>>()                                                   \
      .Attr<int64_t>("num_threads")

XLA_FFI_DEFINE_HANDLER_SYMBOL(FdCompositeForwardF32, Forward<ffi::F32>,
                              FD_FORWARD_BINDING(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(FdCompositeForwardF64, Forward<ffi::F64>,
                              FD_FORWARD_BINDING(ffi::F64));
XLA_FFI_DEFINE_HANDLER_SYMBOL(FdCompositeBackwardF32, Backward<ffi::F32>,
                              FD_BACKWARD_BINDING(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(FdCompositeBackwardF64, Backward<ffi::F64>,
                              FD_BACKWARD_BINDING(ffi::F64));

#define FD_BIN_BINDING(DT)                                                      \
  ffi::Ffi::Bind()                                                              \
      .Arg<ffi::Buffer<ffi::S32>>()                                             \
      .Arg<ffi::Buffer<ffi::S32>>()                                             \
      .Arg<ffi::Buffer<ffi::S32>>()                                             \
      .Arg<ffi::Buffer<DT>>()                                                   \
      .Ret<ffi::Buffer<ffi::S32>>()                                             \
      .Ret<ffi::Buffer<ffi::S32>>()                                             \
      .Ret<ffi::Buffer<ffi::S32>>()                                             \
      .Attr<int64_t>("ntx")                                                     \
      .Attr<int64_t>("max_intersections")                                       \
      .Attr<int64_t>("max_visible")

XLA_FFI_DEFINE_HANDLER_SYMBOL(FdBinF32, Bin<ffi::F32>, FD_BIN_BINDING(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(FdBinF64, Bin<ffi::F64>, FD_BIN_BINDING(ffi::F64));

#define FD_SH_FORWARD_BINDING(DT)                                               \
  ffi::Ffi::Bind()                                                              \
      .Arg<ffi::Buffer<DT>>()                                                   \
      .Arg<ffi::Buffer<DT>>()                                                   \
      .Ret<ffi::Buffer<DT>>()                                                   \
      .Attr<int64_t>("degree")                                                  \
      .Attr<int64_t>("num_threads")

#define FD_SH_BACKWARD_BINDING(DT)                                              \
  ffi::Ffi::Bind()                                                              \
      .Arg<ffi::Buffer<DT>>()                                                   \
      .Arg<ffi::Buffer<DT>>()                                                   \
      .Arg<ffi::Buffer<DT>>()                                                   \
      .Ret<ffi::Buffer<DT>>()                                                   \
      .Ret<ffi::Buffer<DT>>()                                                   \
      .Attr<int64_t>("degree")                                                  \
      .Attr<int64_t>("num_threads")

XLA_FFI_DEFINE_HANDLER_SYMBOL(FdShForwardF32, ShForward<ffi::F32>, FD_SH_FORWARD_BINDING(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(FdShForwardF64, ShForward<ffi::F64>, FD_SH_FORWARD_BINDING(ffi::F64));
XLA_FFI_DEFINE_HANDLER_SYMBOL(FdShBackwardF32, ShBackward<ffi::F32>, FD_SH_BACKWARD_BINDING(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(FdShBackwardF64, ShBackward<ffi::F64>, FD_SH_BACKWARD_BINDING(ffi::F64));
