// native_binning.h: part of native_kernels.cc (one translation unit; native.py compiles that
// file and hashes every native_*.h beside it).
// The binning kernel (binning.bin_gaussians by counting).
#pragma once

#include "native_util.h"

namespace {

// Binning: the sorted per-tile lists of binning.bin_gaussians, by counting instead of sorting
// intersections. Gaussians are ordered by depth once (stable: ties keep index order),
// then each drops its kept tiles into the tiles' lists in that order, so every list is
// sorted by (depth rank) as the XLA path's (tile, rank) key sort leaves it.
//   t0 [B, N, 2], span [B, N, 2], counts [B, N] int32 (binning.tile_ranges), z [B, N]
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

}  // namespace
