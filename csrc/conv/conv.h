// Sparse convolution: kernel maps and gather-GEMM-scatter on the CPU (CUDA kernels go beside).
#pragma once

#include "common.h"

namespace sgn {

// Kernel maps (kernel_map_cpu.cpp).
at::Tensor subm_map_cpu(const at::Tensor& coords, at::IntArrayRef spatial_shape, int64_t batch_size,
                        at::IntArrayRef kernel_size, at::IntArrayRef dilation);
std::tuple<at::Tensor, at::Tensor> conv_map_cpu(const at::Tensor& coords, at::IntArrayRef spatial_shape,
                                                int64_t batch_size, at::IntArrayRef kernel_size,
                                                at::IntArrayRef stride, at::IntArrayRef padding,
                                                at::IntArrayRef dilation, at::IntArrayRef out_shape);
at::Tensor invert_map_cpu(const at::Tensor& nbr, int64_t n_in);

// Convolution given a map (sparse_conv_cpu.cpp).
//   out[i] = bias + sum_k x[nbr[i, k]] @ weight[k];  x [N_in, Cin], weight [K, Cin, Cout], nbr [N_out, K].
//   centre >= 0: offset whose map is the identity (read without a gather).
//   algo: 0 auto, 1 tiled GEMM, 2 fused row kernel (small channel counts).
//   reverse: offset k reads column K-1-k of nbr (the transpose of a submanifold map, mirrored).
at::Tensor conv_forward_cpu(const at::Tensor& x, const at::Tensor& weight, const c10::optional<at::Tensor>& bias,
                            const at::Tensor& nbr, int64_t centre, int64_t algo, bool reverse);
// grad_weight[k] = sum_i x[nbr[i, k]]^T grad_out[i]  -> [K, Cin, Cout]
at::Tensor conv_weight_grad_cpu(const at::Tensor& x, const at::Tensor& grad_out, const at::Tensor& nbr,
                                int64_t centre, int64_t algo);

}  // namespace sgn
