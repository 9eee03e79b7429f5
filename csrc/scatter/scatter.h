// Scatter reductions: src [N, C] rows into dim_size slots by index [N] (int64).
#pragma once

#include "common.h"

namespace sgn {

at::Tensor scatter_count_cpu(const at::Tensor& index, int64_t dim_size);
at::Tensor scatter_sum_cpu(const at::Tensor& src, const at::Tensor& index, int64_t dim_size);
// values [M, C] (0 where a slot is empty) and argmax [M, C] (first row attaining the max; N if empty)
std::tuple<at::Tensor, at::Tensor> scatter_max_cpu(const at::Tensor& src, const at::Tensor& index, int64_t dim_size);

}  // namespace sgn
