// The implicit-GEMM CUDA convolution (implicit_gemm_cuda.cu): which CUDA path a conv takes, and
// the rules of the implicit kernels that both the host code and the kernels use.
//
// The kernels are output-stationary: a block owns a tile of 64 output rows x BN output channels
// (forward; the input gradient is the forward over the transposed map) or of 64 (32) input x 64
// (32) output channels of one offset and one chunk of rows (weight gradient). The forward loops
// the K offsets, skips those with no active pair among the tile's rows, gathers the tile's map
// column and its input rows into shared memory and multiplies: register-blocked FMA (4 x 4
// outputs a thread) for float32 / float64, WMMA tensor cores for float16 / bfloat16 (and tf32 for
// float32 when torch.backends.cuda.matmul.allow_tf32 is set), accumulating in float32. Output rows
// are taken in the order of their offset masks (a stable sort), so that a tile's rows share their
// active offsets and more (tile, offset) pairs are skipped (from kImplicitSortRows rows on). Deterministic: every output element is
// summed by one thread (or one warp's fragment) in a fixed order (offsets, then input channels);
// the weight gradient sums fixed row chunks into float partials, added in chunk order by
// sum_partials (conv_rules.h). No float atomics.
#pragma once

#include <ATen/ATen.h>

#include <cstdint>
#include <cstdlib>

#include "common/hd.h"
#include "conv/conv_rules.h"

namespace sgn {

constexpr int64_t kAlgoImplicitGemm = 6;
// The per-offset flags of a tile live in static shared memory (4 KiB): wider kernels (more than
// 10x10x10 offsets) take the other paths.
constexpr int64_t kImplicitMaxOffsets = 1024;
// Narrower convs (a network's first layer on 3-4 input channels) keep the fused kernel, whose
// one thread per output wastes nothing on padding channels to a tile.
constexpr int64_t kImplicitMinChannels = 8;
// Float32 / float64 convs of fewer output rows than this (64 tiles) keep the other paths under
// auto: a few FMA tiles leave most of a GPU idle, where the fused kernel's thread per output does
// not (benchmarks/gpu_model.py; on tensor cores the implicit GEMM wins at every size there).
constexpr int64_t kImplicitMinRows = 4096;
// Rows are sorted by offset mask from this many on (below, the sort's launches cost more than
// the (tile, offset) pairs it saves).
constexpr int64_t kImplicitSortRows = 8192;
// The two row thresholds can be moved for a process (SGN_CUDA_IMPLICIT_MIN_ROWS,
// SGN_CUDA_IMPLICIT_SORT_ROWS): to tune them on a GPU, and so that the CUDA simulation's tests
// reach both on small inputs.
inline int64_t env_rows(const char* name, int64_t fallback) {
  const char* v = std::getenv(name);
  return v && *v ? std::atoll(v) : fallback;
}
inline int64_t implicit_min_rows() { return env_rows("SGN_CUDA_IMPLICIT_MIN_ROWS", kImplicitMinRows); }
inline int64_t implicit_sort_rows() { return env_rows("SGN_CUDA_IMPLICIT_SORT_ROWS", kImplicitSortRows); }
// Bytes of float partials the weight gradient may hold: wide layers on many rows take longer chunks.
constexpr int64_t kImplicitGradBudget = int64_t(64) << 20;

enum class CudaConvPath { kFused, kGemm, kImplicit };

// The CUDA path of a conv (forward, input gradient and weight gradient alike). algo: 1 / 4 the
// im2col + cuBLAS GEMM, 2 / 3 the fused kernel, 6 the implicit GEMM; 0 (auto):
//   - a 1x1x1 submanifold conv (K == 1, centre 0): one cuBLAS GEMM on the features;
//   - Cin and Cout >= kImplicitMinChannels (and K <= kImplicitMaxOffsets): the implicit GEMM in
//     float16 / bfloat16 on tensor cores (compute 8.0+) at any size; in float32 / float64 from
//     kImplicitMinRows output rows on, the fused kernel below (any width);
//   - else the fused kernel up to kFusedMaxChannels wide, the im2col GEMM beyond.
// sixteen_bit: float16 / bfloat16; tensor_cores: the device runs WMMA for them and tf32.
inline CudaConvPath cuda_conv_path(int64_t n_out, int64_t cin, int64_t cout, int64_t K, int64_t centre, int64_t algo,
                                   bool sixteen_bit, bool tensor_cores) {
  if (algo == kAlgoImplicitGemm) {
    TORCH_CHECK(K <= kImplicitMaxOffsets, "sgn: conv algo 6 (implicit GEMM) takes up to ", kImplicitMaxOffsets,
                " kernel offsets, got ", K);
    TORCH_CHECK(!sixteen_bit || tensor_cores,
                "sgn: conv algo 6 (implicit GEMM) in float16 / bfloat16 needs tensor cores (compute capability 8.0+)");
    return CudaConvPath::kImplicit;
  }
  if (algo != 0) return use_fused(cin, cout, algo) ? CudaConvPath::kFused : CudaConvPath::kGemm;
  if (K == 1 && centre == 0) return CudaConvPath::kGemm;
  if (cin >= kImplicitMinChannels && cout >= kImplicitMinChannels && K <= kImplicitMaxOffsets) {
    if (!sixteen_bit) return n_out >= implicit_min_rows() ? CudaConvPath::kImplicit : CudaConvPath::kFused;
    if (tensor_cores) return CudaConvPath::kImplicit;
  }
  return use_fused(cin, cout, 0) ? CudaConvPath::kFused : CudaConvPath::kGemm;
}

// A row's active offsets as a 64-bit key: bit k for K <= 64, else offsets folded onto 64 bits
// (k * 64 / K). Rows sorted by it share their active offsets with their tile's other rows.
SGN_HD uint64_t row_offset_mask(const int32_t* row, int64_t K) {
  uint64_t m = 0;
  for (int64_t k = 0; k < K; ++k)
    if (row[k] >= 0) m |= uint64_t(1) << (K <= 64 ? k : k * 64 / K);
  return m;
}

// Rows of a weight-gradient chunk: kDeviceGradChunk (so that narrow layers sum exactly as the fused
// kernel's partials do), doubled until the float partials fit kImplicitGradBudget and the chunks
// a grid's z dimension (65535).
inline int64_t implicit_wgrad_chunk_rows(int64_t n_out, int64_t weight_numel) {
  int64_t rows = kDeviceGradChunk;
  auto chunks = [&] { return (n_out + rows - 1) / rows; };
  while (rows < n_out && (chunks() * weight_numel * 4 > kImplicitGradBudget || chunks() > 65535)) rows *= 2;
  return rows;
}

// The kernels' host side (implicit_gemm_cuda.cu): the forward (reverse: the mirrored map, as
// conv_forward), the weight gradient [K, Cin, Cout], and whether the current GPU has the tensor
// cores the 16-bit and tf32 kernels use.
at::Tensor implicit_conv_forward(const at::Tensor& x, const at::Tensor& weight, const at::Tensor& bias,
                                 const at::Tensor& nbr, bool reverse);
at::Tensor implicit_conv_weight_grad(const at::Tensor& x, const at::Tensor& grad_out, const at::Tensor& nbr);
bool cuda_tensor_cores();

}  // namespace sgn
