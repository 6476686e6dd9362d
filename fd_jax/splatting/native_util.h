// native_util.h: part of native_kernels.cc (one translation unit; native.py compiles that
// file and hashes every native_*.h beside it).
// Shared by the kernels: the SIMD types and exp, the fault hook of test builds, the
// thread pool (ParallelFor), the exception guard of every handler (Guarded) and the
// operand shape checks.

#pragma once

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

}  // namespace
