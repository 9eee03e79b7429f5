// The fused output head, upsample_head: out[B, 2X, 2Y, 2Z, K] = Linear(LayerNorm(trilinear x2
// with align_corners (x)) for x[B, X, Y, Z, C]. CPU in upsample_head_cpu.cpp, CUDA in
// upsample_head_cuda.cu; the arithmetic they share (the source taps) is below.
#pragma once

#include <cstdint>

#include "common/checks.h"
#include "common/hd.h"

namespace sgn {

// Shapes, dtypes (float32 / float64, all the same) and devices, naming the argument.
void check_upsample_head_args(const at::Tensor& x, const at::Tensor& norm_weight, const at::Tensor& norm_bias,
                              const at::Tensor& weight, const at::Tensor& bias);

namespace head {

// The two source taps of output index o along an axis of an align_corners=True linear
// resize from n_in to n_out samples, as torch computes them: source position
// o * (n_in - 1) / (n_out - 1) in T, taps i0 = floor and i1 = min(i0 + 1, n_in - 1), weights
// l0 + l1 = 1 (the identity when the sizes agree).
template <typename T>
struct Taps {
  int64_t i0, i1;
  T l0, l1;
};

template <typename T>
SGN_HD_FORCE Taps<T> taps(int64_t o, int64_t n_in, int64_t n_out) {
  Taps<T> t;
  if (n_in == n_out) {
    t.i0 = t.i1 = o;
    t.l0 = T(1), t.l1 = T(0);
    return t;
  }
  const T scale = n_out > 1 ? T(n_in - 1) / T(n_out - 1) : T(0);
  const T src = scale * T(o);
  t.i0 = (int64_t)src;
  t.i1 = t.i0 + (t.i0 < n_in - 1 ? 1 : 0);
  T l1 = src - T(t.i0);
  l1 = l1 < T(0) ? T(0) : (l1 > T(1) ? T(1) : l1);
  t.l1 = l1, t.l0 = T(1) - l1;
  return t;
}

}  // namespace head
}  // namespace sgn
