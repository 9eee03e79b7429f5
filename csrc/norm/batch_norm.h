// The fused BatchNorm (+ ReLU) over rows, batch_norm_relu: y[N, C] = relu?((x - mean) * invstd *
// weight + bias) with the batch's statistics (training, which updates the running ones as torch's
// BatchNorm does) or the running ones (eval), and its backward. CPU in batch_norm_cpu.cpp (other
// devices run torch's batch_norm and relu: sgn/sparse/batch_norm.py); the per-element arithmetic
// is below, written once for any device.
#pragma once

#include <cstdint>

#include "common/checks.h"
#include "common/hd.h"

namespace sgn {

// Shapes, dtypes (float32 / float64, all the same) and devices, naming the argument.
void check_batch_norm_relu_args(const at::Tensor& x, const c10::optional<at::Tensor>& weight,
                                const c10::optional<at::Tensor>& bias, const c10::optional<at::Tensor>& running_mean,
                                const c10::optional<at::Tensor>& running_var, bool training);
void check_batch_norm_relu_backward_args(const at::Tensor& grad, const at::Tensor& x, const at::Tensor& y,
                                         const c10::optional<at::Tensor>& weight, const at::Tensor& mean,
                                         const at::Tensor& invstd);

namespace norm {

// One output: x * scale + shift (scale = invstd * weight, shift = bias - mean * scale, as torch's
// CPU batch_norm applies it), then the ReLU when asked. A NaN stays NaN, as torch's relu keeps it.
template <typename T>
SGN_HD_FORCE T apply(T x, T scale, T shift, bool relu) {
  const T v = x * scale + shift;
  return relu && v < T(0) ? T(0) : v;
}

// The gradient that reaches the normalisation: ReLU's backward on its output y (torch's
// threshold_backward: 0 where y <= 0, else the gradient, a NaN output's included).
template <typename T>
SGN_HD_FORCE T relu_grad(T g, T y, bool relu) {
  return relu && y <= T(0) ? T(0) : g;
}

// Chan's merge of two partial (count, mean, sum of squared deviations) of one channel, a then b:
// the partials of the rows of both.
SGN_HD_FORCE void merge_moments(double& n, double& mean, double& m2, double nb, double mean_b, double m2_b) {
  if (nb == 0) return;
  const double total = n + nb, delta = mean_b - mean;
  mean += delta * (nb / total);
  m2 += m2_b + delta * delta * (n * nb / total);
  n = total;
}

}  // namespace norm
}  // namespace sgn
