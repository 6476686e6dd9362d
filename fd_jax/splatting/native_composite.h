// native_composite.h: part of native_kernels.cc (one translation unit; native.py compiles that
// file and hashes every native_*.h beside it).
// The tile compositing, forward and backward (shapes and rules: native_kernels.cc).
#pragma once

#include "native_util.h"

namespace {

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

// The lane sums of a slot's ten gradient vectors, each ((l0 + l1) + (l2 + l3)) + ((l4 +
// l5) + (l6 + l7)): a transposing tree of shuffles (14 shuffles and 7 adds give eight
// sums, where lane-by-lane sums take 56 dependent scalar adds; 7-10 % of the backward's
// time, benchmarks/threads_bench.py --backward-ab). Compilers without
// __builtin_shufflevector (GCC < 12), and the test build (FD_JAX_SCALAR_LANE_SUMS, which
// tests/native_kernels_test.py checks against this), add the same tree lane by lane: the
// same bits.
template <typename V, typename R>
inline void LaneSums(const V (&a)[kAttrs], R* out) {
  static_assert(kLanes == 8 && kAttrs == 10, "the tree below is written for 8 lanes, 10 sums");
#if !defined(FD_JAX_SCALAR_LANE_SUMS) && \
    (defined(__clang__) || (defined(__GNUC__) && __GNUC__ >= 12))
#define FD_PICK(x, y, ...) __builtin_shufflevector(x, y, __VA_ARGS__)
  // Level 1: pairs of lanes, two vectors interleaved: [a(01), b(01), a(23), b(23), ...].
  const auto pairs = [](V x, V y) {
    return FD_PICK(x, y, 0, 8, 2, 10, 4, 12, 6, 14) + FD_PICK(x, y, 1, 9, 3, 11, 5, 13, 7, 15);
  };
  // Level 2: quads, four vectors: [a(0-3), b(0-3), c(0-3), d(0-3), a(4-7), ...].
  const auto quads = [](V x, V y) {
    return FD_PICK(x, y, 0, 1, 8, 9, 4, 5, 12, 13) + FD_PICK(x, y, 2, 3, 10, 11, 6, 7, 14, 15);
  };
  // Level 3: the two halves: [a, b, ..., h].
  const auto halves = [](V x, V y) {
    return FD_PICK(x, y, 0, 1, 2, 3, 8, 9, 10, 11) + FD_PICK(x, y, 4, 5, 6, 7, 12, 13, 14, 15);
  };
#undef FD_PICK
  const V p89 = pairs(a[8], a[9]), q89 = quads(p89, p89);
  const V first = halves(quads(pairs(a[0], a[1]), pairs(a[2], a[3])),
                         quads(pairs(a[4], a[5]), pairs(a[6], a[7])));
  const V last = halves(q89, q89);
  for (int j = 0; j < 8; ++j) out[j] = first[j];
  out[8] = last[0];
  out[9] = last[1];
#else
  for (int j = 0; j < kAttrs; ++j)
    out[j] = ((a[j][0] + a[j][1]) + (a[j][2] + a[j][3])) +
             ((a[j][4] + a[j][5]) + (a[j][6] + a[j][7]));
#endif
}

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
    LaneSums(acc, sums);
    sink.Add((a - in.table) / kAttrs, sums);
    if ((k & 3) == 3 && s.AllDone()) break;
  }
}

// Checks the compositing operands (shapes: native_kernels.cc's header) and reads their sizes.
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

}  // namespace
