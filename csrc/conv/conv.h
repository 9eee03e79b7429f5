// Sparse convolution: kernel maps and gather-GEMM-scatter. CPU kernels in *_cpu.cpp, CUDA
// kernels in *_cuda.cu beside them; the per-element rules both use are in map_rules.h and
// conv_rules.h, the argument checks (device-neutral) here.
#pragma once

#include <string>

#include "common/checks.h"
#include "common/grid.h"

namespace sgn {

// Argument checks shared by both devices (checks.cpp).
void check_triple(at::IntArrayRef v, const char* name, int64_t min_value);
void check_subm_args(const at::Tensor& coords, at::IntArrayRef kernel_size, at::IntArrayRef dilation);
void check_conv_map_args(const at::Tensor& coords, at::IntArrayRef kernel_size, at::IntArrayRef stride,
                         at::IntArrayRef padding, at::IntArrayRef dilation, at::IntArrayRef out_shape);
void check_map(const at::Tensor& nbr);  // int32 [N_out, K], contiguous
void check_conv_args(const at::Tensor& x, const at::Tensor& weight, const c10::optional<at::Tensor>& bias,
                     const at::Tensor& nbr, int64_t centre);
void check_weight_grad_args(const at::Tensor& x, const at::Tensor& grad_out, const at::Tensor& nbr,
                            int64_t centre);
// Every entry of a CPU map below n_rows (the rows it indexes; negative entries are inactive
// pairs): the first one that is not is named, "(<rows_what>)" after it. One pass over the map,
// so the convs check only maps they did not build (check_map = false from sgn.sparse's layers).
void check_map_entries(const at::Tensor& nbr, int64_t n_rows, const std::string& rows_what);
// The same for a map on any device: one reduction and one sync on a GPU, then the CPU names it.
inline void check_map_entries_on_device(const at::Tensor& nbr, int64_t n_rows, const std::string& rows_what) {
  if (nbr.numel() == 0) return;
  if (nbr.max().item<int32_t>() >= n_rows) {
    check_map_entries(nbr.cpu(), n_rows, rows_what);
    TORCH_CHECK(false, "sgn: nbr entry out of range (", rows_what, ")");
  }
}

// The CPU runs of the CUDA kernels' per-element code, conv algo 3 / 4 (device_rules_cpu.cpp):
// slow, so that CPU tests check what the GPU computes.
void forward_rules_fused(const at::Tensor& x, const at::Tensor& weight, const at::Tensor& bias, const at::Tensor& nbr,
                         at::Tensor& out, bool reverse);
void weight_grad_rules_fused(const at::Tensor& x, const at::Tensor& grad_out, const at::Tensor& nbr, at::Tensor& gw);
void gather_rules(const at::Tensor& x, const at::Tensor& nbr, at::Tensor& col, int64_t r0, bool reverse);

// Kernel maps (kernel_map_cpu.cpp).
at::Tensor subm_map_cpu(const at::Tensor& coords, at::IntArrayRef spatial_shape, int64_t batch_size,
                        at::IntArrayRef kernel_size, at::IntArrayRef dilation);
// transposed: the site rule of a transposed conv (outputs at every site the kernel reaches).
std::tuple<at::Tensor, at::Tensor> conv_map_cpu(const at::Tensor& coords, at::IntArrayRef spatial_shape,
                                                int64_t batch_size, at::IntArrayRef kernel_size,
                                                at::IntArrayRef stride, at::IntArrayRef padding,
                                                at::IntArrayRef dilation, at::IntArrayRef out_shape,
                                                bool transposed);
at::Tensor invert_map_cpu(const at::Tensor& nbr, int64_t n_in);

// Convolution given a map (sparse_conv_cpu.cpp).
//   out[i] = bias + sum_k x[nbr[i, k]] @ weight[k];  x [N_in, Cin], weight [K, Cin, Cout], nbr [N_out, K].
//   centre >= 0: offset whose map is the identity (read without a gather).
//   algo: 0 auto, 1 tiled GEMM (BLAS per offset), 2 fused row kernel (small channel counts),
//     3 / 4 the CUDA kernels' per-element code (conv_rules.h) and im2col path run on the host:
//     slow, for tests; 5 (CPU) register-blocked float32 kernels (blocked_cpu.h), what auto
//     picks on the CPU for float32 convs whose Cout is a multiple of the vector width.
//   reverse: offset k reads column K-1-k of nbr (the transpose of a submanifold map, mirrored).
//   check_map: verify that nbr's entries index rows of x (check_map_entries); sgn.sparse passes
//     false for the maps it built for x, which hold by construction.
at::Tensor conv_forward_cpu(const at::Tensor& x, const at::Tensor& weight, const c10::optional<at::Tensor>& bias,
                            const at::Tensor& nbr, int64_t centre, int64_t algo, bool reverse, bool check_map);
// grad_weight[k] = sum_i x[nbr[i, k]]^T grad_out[i]  -> [K, Cin, Cout]
at::Tensor conv_weight_grad_cpu(const at::Tensor& x, const at::Tensor& grad_out, const at::Tensor& nbr,
                                int64_t centre, int64_t algo, bool check_map);

}  // namespace sgn
