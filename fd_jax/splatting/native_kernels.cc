// The rasterizer's hot loops as XLA:CPU custom calls (XLA FFI): tile compositing and its
// VJP, binning, and the spherical-harmonics colour and its VJP. Built and loaded by
// fd_jax/splatting/native.py (see its docstring for when they run); each computes what an
// XLA path of fd_jax/splatting/rasterizer.py or sh.py computes, and
// tests/native_kernels_test.py compares them.
//
// Compositing: the same front-to-back rules and VJP as `compositing.forward_loop` and
// `compositing.backward_loop`, one tile at a time: a tile's per-pixel state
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

// The code is in the native_*.h headers beside this file, one topic each (util:
// SIMD, threads, errors, shape checks; composite; binning; sh); this file includes them
// and defines the FFI handler symbols.

#include "native_util.h"
#include "native_composite.h"
#include "native_binning.h"
#include "native_sh.h"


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
