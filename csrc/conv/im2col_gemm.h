// The GEMM path of the CUDA convolution, written once in ATen calls so that it runs on
// either device: output rows in fixed chunks; each chunk gathers its inputs for all K
// offsets into col [rows, K * Cin] (zeros where a neighbour is inactive) and does one GEMM
// with the weight as [K * Cin, Cout]. No atomics, and chunk sizes depend only on shapes,
// so results are bit-identical run to run. `gather(col, r0, reverse)` fills col for the
// output rows r0 .. r0 + col.size(0) (a CUDA kernel, or a host loop in the CPU tests).
#pragma once

#include <ATen/ATen.h>

#include <algorithm>

namespace sgn {

inline int64_t im2col_chunk_rows(int64_t n_out, int64_t K, int64_t cin, int64_t elem_size) {
  constexpr int64_t kBudget = int64_t(64) << 20;  // bytes of col per chunk
  const int64_t rows = std::max<int64_t>(256, kBudget / std::max<int64_t>(1, K * cin * elem_size));
  return std::min(rows, n_out);
}

// Calls step(r0, rows) for the fixed chunks of n_out rows.
template <typename Step>
void for_each_chunk(int64_t n_out, int64_t rows, const Step& step) {
  for (int64_t r0 = 0; r0 < n_out; r0 += rows) step(r0, std::min(rows, n_out - r0));
}

// out [N_out, Cout] = bias + sum_k x[nbr[:, k]] @ weight[k]; weight [K, Cin, Cout].
// centre == 0 with K == 1 (a 1x1x1 submanifold conv) is a plain GEMM on x.
template <typename Gather>
at::Tensor im2col_forward(const at::Tensor& x, const at::Tensor& weight, const at::Tensor& bias, int64_t n_out,
                          int64_t centre, bool reverse, const Gather& gather) {
  const int64_t K = weight.size(0), cin = weight.size(1), cout = weight.size(2);
  auto out = at::empty({n_out, cout}, x.options());
  if (n_out == 0) return out;
  const auto w2 = weight.view({K * cin, cout});
  auto gemm_into = [&](at::Tensor o, const at::Tensor& a) {  // o = bias + a @ w2
    if (bias.defined())
      at::addmm_out(o, bias, a, w2);
    else
      at::mm_out(o, a, w2);
  };
  if (K == 1 && centre == 0) {
    gemm_into(out, x);
    return out;
  }
  const int64_t rows = im2col_chunk_rows(n_out, K, cin, x.element_size());
  auto col = at::empty({rows, K * cin}, x.options());
  for_each_chunk(n_out, rows, [&](int64_t r0, int64_t nr) {
    auto c = col.narrow(0, 0, nr);
    gather(c, r0, reverse);
    gemm_into(out.narrow(0, r0, nr), c);
  });
  return out;
}

// grad_weight [K, Cin, Cout] = sum over chunks of col^T @ grad_out[chunk], chunks summed in
// order in float32 (float64 for double): half / bfloat16 partials never accumulate in 16 bits.
template <typename Gather>
at::Tensor im2col_weight_grad(const at::Tensor& x, const at::Tensor& grad_out, int64_t K, int64_t centre,
                              const Gather& gather) {
  const int64_t n_out = grad_out.size(0), cin = x.size(1), cout = grad_out.size(1);
  const auto acc_type = x.scalar_type() == at::kDouble ? at::kDouble : at::kFloat;
  auto acc = at::zeros({K * cin, cout}, x.options().dtype(acc_type));
  if (n_out > 0 && K == 1 && centre == 0) {
    acc.add_(at::mm(x.t(), grad_out));
  } else if (n_out > 0) {
    const int64_t rows = im2col_chunk_rows(n_out, K, cin, x.element_size());
    auto col = at::empty({rows, K * cin}, x.options());
    for_each_chunk(n_out, rows, [&](int64_t r0, int64_t nr) {
      auto c = col.narrow(0, 0, nr);
      gather(c, r0, false);
      auto g = grad_out.narrow(0, r0, nr);
      if (x.scalar_type() == acc_type)
        acc.addmm_(c.t(), g);
      else
        acc.add_(at::mm(c.t(), g));
    });
  }
  return acc.to(x.scalar_type()).view({K, cin, cout});
}

}  // namespace sgn
