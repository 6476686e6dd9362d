// native_sh.h: part of native_kernels.cc (one translation unit; native.py compiles that
// file and hashes every native_*.h beside it).
// The spherical-harmonics colour kernel and its VJP.
#pragma once

#include "native_util.h"

namespace {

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
