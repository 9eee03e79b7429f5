// Sparse convolution: kernel maps and gather-GEMM-scatter. CPU kernels in *_cpu.cpp, CUDA
// kernels in *_cuda.cu beside them; the per-element rules both use are in map_rules.h and
// conv_rules.h, the argument checks (device-neutral) here.
#pragma once

#include "common/checks.h"
#include "common/grid.h"

namespace sgn {

// Argument checks shared by both devices (kernel_map_cpu.cpp, sparse_conv_cpu.cpp).
void check_triple(at::IntArrayRef v, const char* name, int64_t min_value);
void check_subm_args(const at::Tensor& coords, at::IntArrayRef kernel_size, at::IntArrayRef dilation);
void check_conv_map_args(const at::Tensor& coords, at::IntArrayRef kernel_size, at::IntArrayRef stride,
                         at::IntArrayRef padding, at::IntArrayRef dilation, at::IntArrayRef out_shape);
void check_map(const at::Tensor& nbr);  // int32 [N_out, K], contiguous
void check_conv_args(const at::Tensor& x, const at::Tensor& weight, const c10::optional<at::Tensor>& bias,
                     const at::Tensor& nbr, int64_t centre);
void check_weight_grad_args(const at::Tensor& x, const at::Tensor& grad_out, const at::Tensor& nbr,
                            int64_t centre);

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
//   algo: 0 auto, 1 tiled GEMM (BLAS per offset), 2 fused row kernel (small channel counts),
//     3 / 4 the CUDA kernels' per-element code (conv_rules.h) and im2col path run on the host:
//     slow, for tests; 5 (CPU) register-blocked float32 kernels (blocked_cpu.h), what auto
//     picks for float32 convs too wide for the fused kernel.
//   reverse: offset k reads column K-1-k of nbr (the transpose of a submanifold map, mirrored).
at::Tensor conv_forward_cpu(const at::Tensor& x, const at::Tensor& weight, const c10::optional<at::Tensor>& bias,
                            const at::Tensor& nbr, int64_t centre, int64_t algo, bool reverse);
// grad_weight[k] = sum_i x[nbr[i, k]]^T grad_out[i]  -> [K, Cin, Cout]
at::Tensor conv_weight_grad_cpu(const at::Tensor& x, const at::Tensor& grad_out, const at::Tensor& nbr,
                                int64_t centre, int64_t algo);

}  // namespace sgn
