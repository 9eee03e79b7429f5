// The implicit-GEMM convolution on the GPU (the design: implicit_gemm.h). Four kernel families:
//   implicit_forward_fma_kernel   float32 / float64, tile 64 rows x BN (16, 32, 64) channels,
//                                 256 / 128 / 64 threads of 4 x 4 outputs
//   implicit_forward_mma_kernel   float16 / bfloat16 / tf32 tensor cores, tile 64 x BN (32, 64),
//                                 4 warps of 32 x BN/2, float accumulators
//   implicit_wgrad_fma_kernel     float32 / float64, 32 x 32 weight entries of one offset, one row chunk
//   implicit_wgrad_mma_kernel     tensor cores, 64 x 64 weight entries of one offset, one row chunk
// The FMA kernels sum each output in the fused kernel's order (conv_rules.h: offsets ascending,
// input channels ascending, inactive pairs skipped; the weight gradient's 512-row partials), so
// that they give its results bit for bit where the compiler contracts neither; the tensor-core
// kernels add the same terms in 16 (tf32: 8) channel steps inside each fragment.
#include <ATen/Context.h>
#include <ATen/Dispatch.h>
#include <ATen/OpMathType.h>
#include <ATen/cuda/CUDAContext.h>
#include <mma.h>

#include <algorithm>

#include "common/cuda_block.cuh"
#include "common/cuda_launch.cuh"
#include "conv/conv.h"
#include "conv/implicit_gemm.h"

namespace sgn {

namespace {

constexpr int kTM = 4, kTN = 4;  // outputs per thread of the FMA kernels
constexpr int kBK = 16;          // input channels (forward) or rows (weight gradient) per step
constexpr int kBM = 64;          // output rows of a forward tile

// A tensor-core tile's types: what WMMA multiplies, and the tile's element in memory.
template <typename scalar_t>
struct Mma;
template <>
struct Mma<at::Half> {
  using frag_t = __half;
  using mem_t = __half;
  static constexpr int K = 16;
};
template <>
struct Mma<at::BFloat16> {
  using frag_t = __nv_bfloat16;
  using mem_t = __nv_bfloat16;
  static constexpr int K = 16;
};
template <>
struct Mma<float> {
  using frag_t = nvcuda::wmma::precision::tf32;
  using mem_t = float;
  static constexpr int K = 8;
};

// A value as the tensor-core tile holds it: 16-bit values as they are, float rounded to tf32.
template <typename scalar_t>
__device__ __forceinline__ typename Mma<scalar_t>::mem_t to_tile(scalar_t v) {
  return static_cast<typename Mma<scalar_t>::mem_t>(v);
}
template <>
__device__ __forceinline__ float to_tile<float>(float v) {
  return nvcuda::wmma::__float_to_tf32(v);
}

// Output row r of tile i0: the r-th in `order` (rows sorted by offset mask), -1 past the end.
__device__ __forceinline__ int32_t tile_row(const int32_t* order, int64_t i0, int r, int64_t n_out) {
  return i0 + r < n_out ? (order ? order[i0 + r] : (int32_t)(i0 + r)) : -1;
}

// flags[k] = 1 where some row of the tile has an active pair at offset k: each warp votes over
// the rows for its offsets. Ends with a barrier.
template <int BM, int NT>
__device__ void tile_offsets(const int32_t* nbr, smem_ptr<const int32_t> rows, smem_ptr<int32_t> flags, int64_t K,
                             bool reverse) {
  static_assert(BM % 32 == 0 && NT % 32 == 0, "whole warps over whole rows");
  const int lane = (int)threadIdx.x % 32, warp = (int)threadIdx.x / 32;
  for (int64_t k = warp; k < K; k += NT / 32) {
    const int64_t col = reverse ? K - 1 - k : k;
    bool any = false;
    for (int r0 = 0; r0 < BM; r0 += 32) {
      const int32_t row = rows[r0 + lane];
      any = __any_sync(0xffffffffu, row >= 0 && nbr[(int64_t)row * K + col] >= 0) || any;
    }
    if (lane == 0) flags[k] = any;
  }
  __syncthreads();
}

// The map column of offset k for the tile's rows (src[r] = -1: inactive). Ends with a barrier.
template <int BM, int NT>
__device__ __forceinline__ void tile_sources(const int32_t* nbr, smem_ptr<const int32_t> rows, smem_ptr<int32_t> src,
                                             int64_t K, int64_t col) {
  for (int r = (int)threadIdx.x; r < BM; r += NT) {
    const int32_t row = rows[r];
    src[r] = row < 0 ? -1 : nbr[(int64_t)row * K + col];
  }
  __syncthreads();
}

template <typename scalar_t, int BN>
__global__ void __launch_bounds__((kBM / kTM) * (BN / kTN))
    implicit_forward_fma_kernel(const scalar_t* __restrict__ x, const scalar_t* __restrict__ w,
                                const scalar_t* __restrict__ bias, const int32_t* __restrict__ nbr,
                                const int32_t* __restrict__ order, scalar_t* __restrict__ out, int64_t n_out,
                                int64_t K, int64_t cin, int64_t cout, bool reverse, int64_t n_tiles) {
  using acc_t = at::opmath_type<scalar_t>;
  constexpr int TC = BN / kTN, NT = (kBM / kTM) * TC;
  SGN_SHARED_ARRAY(int32_t, s_row, kBM);
  SGN_SHARED_ARRAY(int32_t, s_src, kBM);
  SGN_SHARED_ARRAY(int32_t, s_flag, kImplicitMaxOffsets);
  SGN_SHARED_ARRAY(scalar_t, s_a, kBM * kBK);
  SGN_SHARED_ARRAY(scalar_t, s_b, kBK * BN);
  const int t = (int)threadIdx.x, tr = t / TC, tc = t % TC;
  const int64_t c0 = (int64_t)blockIdx.y * BN;
  for (int64_t tile = blockIdx.x; tile < n_tiles; tile += gridDim.x) {
    const int64_t i0 = tile * kBM;
    for (int r = t; r < kBM; r += NT) s_row[r] = tile_row(order, i0, r, n_out);
    __syncthreads();
    tile_offsets<kBM, NT>(nbr, s_row, s_flag, K, reverse);
    acc_t acc[kTM][kTN];
    for (int n = 0; n < kTN; ++n) {
      const int64_t c = c0 + tc * kTN + n;
      const acc_t b0 = bias && c < cout ? static_cast<acc_t>(bias[c]) : acc_t(0);
      for (int m = 0; m < kTM; ++m) acc[m][n] = b0;
    }
    for (int64_t k = 0; k < K; ++k) {
      const int32_t active = s_flag[k];  // the same for every thread of the block
      if (!active) continue;
      tile_sources<kBM, NT>(nbr, s_row, s_src, K, reverse ? K - 1 - k : k);
      bool act[kTM];
      for (int m = 0; m < kTM; ++m) {
        const int32_t src = s_src[tr * kTM + m];
        act[m] = src >= 0;
      }
      for (int64_t ci0 = 0; ci0 < cin; ci0 += kBK) {
        const int kn = cin - ci0 < kBK ? (int)(cin - ci0) : kBK;
        for (int e = t; e < kBM * kBK; e += NT) {
          const int r = e / kBK, q = e % kBK;
          const int32_t src = s_src[r];
          s_a[e] = src >= 0 && q < kn ? x[(int64_t)src * cin + ci0 + q] : scalar_t(0);
        }
        for (int e = t; e < kBK * BN; e += NT) {
          const int q = e / BN, c = e % BN;
          s_b[e] = q < kn && c0 + c < cout ? w[(k * cin + ci0 + q) * cout + c0 + c] : scalar_t(0);
        }
        __syncthreads();
        for (int q = 0; q < kn; ++q) {
          acc_t a[kTM], b[kTN];
          for (int m = 0; m < kTM; ++m) {
            const scalar_t v = s_a[(tr * kTM + m) * kBK + q];
            a[m] = static_cast<acc_t>(v);
          }
          for (int n = 0; n < kTN; ++n) {
            const scalar_t v = s_b[q * BN + tc * kTN + n];
            b[n] = static_cast<acc_t>(v);
          }
          for (int m = 0; m < kTM; ++m)
            if (act[m])
              for (int n = 0; n < kTN; ++n) acc[m][n] += a[m] * b[n];
        }
        __syncthreads();
      }
    }
    for (int m = 0; m < kTM; ++m) {
      const int32_t row = s_row[tr * kTM + m];
      if (row < 0) continue;
      for (int n = 0; n < kTN; ++n) {
        const int64_t c = c0 + tc * kTN + n;
        if (c < cout) out[(int64_t)row * cout + c] = static_cast<scalar_t>(acc[m][n]);
      }
    }
    __syncthreads();  // the next tile rewrites s_row, s_flag
  }
}

// Dynamic shared memory of the tensor-core forward: A [64 x (16 + 8)], B [16 x (BN + 8)] as the
// tile element, C [64 x (BN + 4)] floats (the padding keeps WMMA's 256-bit alignment).
template <typename scalar_t, int BN>
constexpr int64_t forward_mma_smem() {
  using mem_t = typename Mma<scalar_t>::mem_t;
  return smem_round(kBM * (kBK + 8) * sizeof(mem_t)) + smem_round(kBK * (BN + 8) * sizeof(mem_t)) +
         smem_round(kBM * (BN + 4) * sizeof(float));
}

template <typename scalar_t, int BN>
__global__ void __launch_bounds__(128)
    implicit_forward_mma_kernel(const scalar_t* __restrict__ x, const scalar_t* __restrict__ w,
                                const scalar_t* __restrict__ bias, const int32_t* __restrict__ nbr,
                                const int32_t* __restrict__ order, scalar_t* __restrict__ out, int64_t n_out,
                                int64_t K, int64_t cin, int64_t cout, bool reverse, int64_t n_tiles) {
#if !defined(__CUDA_ARCH__) || __CUDA_ARCH__ >= 800
  namespace wmma = nvcuda::wmma;
  using mem_t = typename Mma<scalar_t>::mem_t;
  using frag_t = typename Mma<scalar_t>::frag_t;
  constexpr int NT = 128, WN = BN / 2, FN = WN / 16, KS = Mma<scalar_t>::K;
  constexpr int LDA = kBK + 8, LDB = BN + 8, LDC = BN + 4;
  SGN_SHARED_ARRAY(int32_t, s_row, kBM);
  SGN_SHARED_ARRAY(int32_t, s_src, kBM);
  SGN_SHARED_ARRAY(int32_t, s_flag, kImplicitMaxOffsets);
  SGN_DYNAMIC_SHARED(unsigned char, smem);
  const smem_ptr<mem_t> s_a = smem_cast<mem_t>(smem);
  const smem_ptr<mem_t> s_b = smem_cast<mem_t>(smem + smem_round(kBM * LDA * sizeof(mem_t)));
  const smem_ptr<float> s_c =
      smem_cast<float>(smem + smem_round(kBM * LDA * sizeof(mem_t)) + smem_round(kBK * LDB * sizeof(mem_t)));
  const int t = (int)threadIdx.x, warp = t / 32, wm = warp / 2, wn = warp % 2;
  const int64_t c0 = (int64_t)blockIdx.y * BN;
  for (int64_t tile = blockIdx.x; tile < n_tiles; tile += gridDim.x) {
    const int64_t i0 = tile * kBM;
    for (int r = t; r < kBM; r += NT) s_row[r] = tile_row(order, i0, r, n_out);
    __syncthreads();
    tile_offsets<kBM, NT>(nbr, s_row, s_flag, K, reverse);
    wmma::fragment<wmma::accumulator, 16, 16, KS, float> acc[2][FN];
    for (int i = 0; i < 2; ++i)
      for (int j = 0; j < FN; ++j) wmma::fill_fragment(acc[i][j], 0.0f);
    for (int64_t k = 0; k < K; ++k) {
      const int32_t active = s_flag[k];
      if (!active) continue;
      tile_sources<kBM, NT>(nbr, s_row, s_src, K, reverse ? K - 1 - k : k);
      for (int64_t ci0 = 0; ci0 < cin; ci0 += kBK) {
        const int kn = cin - ci0 < kBK ? (int)(cin - ci0) : kBK;
        for (int e = t; e < kBM * kBK; e += NT) {
          const int r = e / kBK, q = e % kBK;
          const int32_t src = s_src[r];
          const scalar_t v = src >= 0 && q < kn ? x[(int64_t)src * cin + ci0 + q] : scalar_t(0);
          s_a[r * LDA + q] = to_tile(v);
        }
        for (int e = t; e < kBK * BN; e += NT) {
          const int q = e / BN, c = e % BN;
          const scalar_t v = q < kn && c0 + c < cout ? w[(k * cin + ci0 + q) * cout + c0 + c] : scalar_t(0);
          s_b[q * LDB + c] = to_tile(v);
        }
        __syncthreads();
        for (int ks = 0; ks < kBK; ks += KS) {
          wmma::fragment<wmma::matrix_a, 16, 16, KS, frag_t, wmma::row_major> fa[2];
          wmma::fragment<wmma::matrix_b, 16, 16, KS, frag_t, wmma::row_major> fb[FN];
          for (int i = 0; i < 2; ++i) wmma::load_matrix_sync(fa[i], s_a + (wm * 32 + i * 16) * LDA + ks, LDA);
          for (int j = 0; j < FN; ++j) wmma::load_matrix_sync(fb[j], s_b + ks * LDB + wn * WN + j * 16, LDB);
          for (int i = 0; i < 2; ++i)
            for (int j = 0; j < FN; ++j) wmma::mma_sync(acc[i][j], fa[i], fb[j], acc[i][j]);
        }
        __syncthreads();
      }
    }
    for (int i = 0; i < 2; ++i)
      for (int j = 0; j < FN; ++j)
        wmma::store_matrix_sync(s_c + (wm * 32 + i * 16) * LDC + wn * WN + j * 16, acc[i][j], LDC, wmma::mem_row_major);
    __syncthreads();
    for (int e = t; e < kBM * BN; e += NT) {
      const int r = e / BN, c = e % BN;
      const int32_t row = s_row[r];
      const int64_t cc = c0 + c;
      if (row < 0 || cc >= cout) continue;
      const float v = s_c[r * LDC + c];
      out[(int64_t)row * cout + cc] = static_cast<scalar_t>(v + (bias ? static_cast<float>(bias[cc]) : 0.0f));
    }
    __syncthreads();  // the next tile rewrites s_row, s_flag, s_c
  }
#endif
}

// The rows [rs, rs + kBK) of a weight-gradient step: src[r] = the input row of row rs + r at
// offset k (-1: inactive or past r1). A barrier that says whether any is active.
__device__ __forceinline__ bool step_sources(const int32_t* nbr, smem_ptr<int32_t> src, int64_t rs, int64_t r1,
                                             int64_t K, int64_t k) {
  const int t = (int)threadIdx.x;
  int32_t s = -1;
  if (t < kBK && rs + t < r1) s = nbr[(rs + t) * K + k];
  if (t < kBK) src[t] = s;
  return __syncthreads_or(s >= 0);
}

// grid: x = tiles of (input channels x output channels), y = offset, z = row chunk
template <typename scalar_t>
__global__ void __launch_bounds__(64)
    implicit_wgrad_fma_kernel(const scalar_t* __restrict__ x, const scalar_t* __restrict__ g,
                              const int32_t* __restrict__ nbr, at::opmath_type<scalar_t>* __restrict__ partial,
                              int64_t n_out, int64_t K, int64_t cin, int64_t cout, int64_t chunk_rows, int64_t tiles_c,
                              int64_t n_tiles) {
  using acc_t = at::opmath_type<scalar_t>;
  constexpr int BM = 32, BN = 32, TC = BN / kTN;
  SGN_SHARED_ARRAY(int32_t, s_src, kBK);
  SGN_SHARED_ARRAY(scalar_t, s_x, kBK * BM);
  SGN_SHARED_ARRAY(scalar_t, s_g, kBK * BN);
  const int t = (int)threadIdx.x, tr = t / TC, tc = t % TC;
  const int64_t k = blockIdx.y, chunk = blockIdx.z;
  const int64_t r0 = chunk * chunk_rows, r1 = r0 + chunk_rows < n_out ? r0 + chunk_rows : n_out;
  for (int64_t tile = blockIdx.x; tile < n_tiles; tile += gridDim.x) {
    const int64_t ci0 = tile / tiles_c * BM, c0 = tile % tiles_c * BN;
    acc_t acc[kTM][kTN] = {};
    for (int64_t rs = r0; rs < r1; rs += kBK) {
      if (!step_sources(nbr, s_src, rs, r1, K, k)) continue;  // no active pair in these rows
      for (int e = t; e < kBK * BM; e += 64) {
        const int r = e / BM, m = e % BM;
        const int32_t src = s_src[r];
        s_x[e] = src >= 0 && ci0 + m < cin ? x[(int64_t)src * cin + ci0 + m] : scalar_t(0);
      }
      for (int e = t; e < kBK * BN; e += 64) {
        const int r = e / BN, n = e % BN;
        s_g[e] = rs + r < r1 && c0 + n < cout ? g[(rs + r) * cout + c0 + n] : scalar_t(0);
      }
      __syncthreads();
      for (int r = 0; r < kBK; ++r) {
        const int32_t src = s_src[r];
        if (src < 0) continue;
        acc_t a[kTM], b[kTN];
        for (int m = 0; m < kTM; ++m) {
          const scalar_t v = s_x[r * BM + tr * kTM + m];
          a[m] = static_cast<acc_t>(v);
        }
        for (int n = 0; n < kTN; ++n) {
          const scalar_t v = s_g[r * BN + tc * kTN + n];
          b[n] = static_cast<acc_t>(v);
        }
        for (int m = 0; m < kTM; ++m)
          for (int n = 0; n < kTN; ++n) acc[m][n] += a[m] * b[n];
      }
      __syncthreads();
    }
    acc_t* p = partial + (chunk * K + k) * cin * cout;
    for (int m = 0; m < kTM; ++m) {
      const int64_t ci = ci0 + tr * kTM + m;
      for (int n = 0; n < kTN; ++n) {
        const int64_t c = c0 + tc * kTN + n;
        if (ci < cin && c < cout) p[ci * cout + c] = acc[m][n];
      }
    }
  }
}

template <typename scalar_t>
constexpr int64_t wgrad_mma_smem() {
  using mem_t = typename Mma<scalar_t>::mem_t;
  return 2 * smem_round(kBK * (64 + 8) * sizeof(mem_t)) + smem_round(64 * (64 + 4) * sizeof(float));
}

template <typename scalar_t>
__global__ void __launch_bounds__(128)
    implicit_wgrad_mma_kernel(const scalar_t* __restrict__ x, const scalar_t* __restrict__ g,
                              const int32_t* __restrict__ nbr, float* __restrict__ partial, int64_t n_out, int64_t K,
                              int64_t cin, int64_t cout, int64_t chunk_rows, int64_t tiles_c, int64_t n_tiles) {
#if !defined(__CUDA_ARCH__) || __CUDA_ARCH__ >= 800
  namespace wmma = nvcuda::wmma;
  using mem_t = typename Mma<scalar_t>::mem_t;
  using frag_t = typename Mma<scalar_t>::frag_t;
  constexpr int BM = 64, BN = 64, NT = 128, KS = Mma<scalar_t>::K;
  constexpr int LDX = BM + 8, LDG = BN + 8, LDC = BN + 4;
  SGN_SHARED_ARRAY(int32_t, s_src, kBK);
  SGN_DYNAMIC_SHARED(unsigned char, smem);
  const smem_ptr<mem_t> s_x = smem_cast<mem_t>(smem);
  const smem_ptr<mem_t> s_g = smem_cast<mem_t>(smem + smem_round(kBK * LDX * sizeof(mem_t)));
  const smem_ptr<float> s_c = smem_cast<float>(smem + 2 * smem_round(kBK * LDX * sizeof(mem_t)));
  const int t = (int)threadIdx.x, warp = t / 32, wm = warp / 2, wn = warp % 2;
  const int64_t k = blockIdx.y, chunk = blockIdx.z;
  const int64_t r0 = chunk * chunk_rows, r1 = r0 + chunk_rows < n_out ? r0 + chunk_rows : n_out;
  for (int64_t tile = blockIdx.x; tile < n_tiles; tile += gridDim.x) {
    const int64_t ci0 = tile / tiles_c * BM, c0 = tile % tiles_c * BN;
    wmma::fragment<wmma::accumulator, 16, 16, KS, float> acc[2][2];
    for (int i = 0; i < 2; ++i)
      for (int j = 0; j < 2; ++j) wmma::fill_fragment(acc[i][j], 0.0f);
    for (int64_t rs = r0; rs < r1; rs += kBK) {
      if (!step_sources(nbr, s_src, rs, r1, K, k)) continue;
      for (int e = t; e < kBK * BM; e += NT) {
        const int r = e / BM, m = e % BM;
        const int32_t src = s_src[r];
        const scalar_t v = src >= 0 && ci0 + m < cin ? x[(int64_t)src * cin + ci0 + m] : scalar_t(0);
        s_x[r * LDX + m] = to_tile(v);
      }
      for (int e = t; e < kBK * BN; e += NT) {
        const int r = e / BN, n = e % BN;
        const scalar_t v = rs + r < r1 && c0 + n < cout ? g[(rs + r) * cout + c0 + n] : scalar_t(0);
        s_g[r * LDG + n] = to_tile(v);
      }
      __syncthreads();
      for (int ks = 0; ks < kBK; ks += KS) {
        // A = the tile's inputs transposed: element (ci, row) at s_x[row * LDX + ci], column-major
        wmma::fragment<wmma::matrix_a, 16, 16, KS, frag_t, wmma::col_major> fa[2];
        wmma::fragment<wmma::matrix_b, 16, 16, KS, frag_t, wmma::row_major> fb[2];
        for (int i = 0; i < 2; ++i) wmma::load_matrix_sync(fa[i], s_x + ks * LDX + wm * 32 + i * 16, LDX);
        for (int j = 0; j < 2; ++j) wmma::load_matrix_sync(fb[j], s_g + ks * LDG + wn * 32 + j * 16, LDG);
        for (int i = 0; i < 2; ++i)
          for (int j = 0; j < 2; ++j) wmma::mma_sync(acc[i][j], fa[i], fb[j], acc[i][j]);
      }
      __syncthreads();
    }
    for (int i = 0; i < 2; ++i)
      for (int j = 0; j < 2; ++j)
        wmma::store_matrix_sync(s_c + (wm * 32 + i * 16) * LDC + wn * 32 + j * 16, acc[i][j], LDC, wmma::mem_row_major);
    __syncthreads();
    float* p = partial + (chunk * K + k) * cin * cout;
    for (int e = t; e < BM * BN; e += NT) {
      const int m = e / BN, n = e % BN;
      const int64_t ci = ci0 + m, c = c0 + n;
      if (ci < cin && c < cout) {
        const float v = s_c[m * LDC + n];
        p[ci * cout + c] = v;
      }
    }
    __syncthreads();  // the next tile rewrites s_c
  }
#endif
}

__global__ void offset_mask_kernel(const int32_t* nbr, int64_t* mask, int64_t n, int64_t K) {
  SGN_CUDA_LOOP(i, n) mask[i] = (int64_t)row_offset_mask(nbr + i * K, K);
}

template <typename scalar_t, typename acc_t>
__global__ void implicit_sum_partials_kernel(const acc_t* partial, scalar_t* gw, int64_t n_chunks, int64_t wsize) {
  SGN_CUDA_LOOP(q, wsize) gw[q] = static_cast<scalar_t>(sum_partials(partial, n_chunks, wsize, q));
}

// Output rows in the order of their offset masks (stable: equal masks keep their order).
at::Tensor rows_by_offset_mask(const at::Tensor& nbr) {
  const int64_t n = nbr.size(0), K = nbr.size(1);
  auto mask = at::empty({n}, nbr.options().dtype(at::kLong));
  SGN_LAUNCH(offset_mask_kernel, n, nbr.data_ptr<int32_t>(), mask.data_ptr<int64_t>(), n, K);
  return std::get<1>(mask.sort(/*stable=*/true, 0, false)).to(at::kInt);
}

bool use_tf32() { return at::globalContext().allowTF32CuBLAS() && cuda_tensor_cores(); }

unsigned int grid_x(int64_t tiles) { return (unsigned int)std::min<int64_t>(tiles, int64_t(1) << 20); }

struct ForwardArgs {
  const at::Tensor &x, &weight, &bias, &nbr;
  bool reverse;
  at::Tensor& out;
};

template <typename scalar_t, int BN>
void launch_forward_fma(const ForwardArgs& a, const int32_t* order) {
  const int64_t n_out = a.nbr.size(0), K = a.nbr.size(1), cin = a.weight.size(1), cout = a.weight.size(2);
  const int64_t tiles = (n_out + kBM - 1) / kBM;
  const dim3 grid(grid_x(tiles), (unsigned int)((cout + BN - 1) / BN));
  SGN_LAUNCH_CONFIG((implicit_forward_fma_kernel<scalar_t, BN>), grid, dim3((kBM / kTM) * (BN / kTN)), 0,
                    a.x.data_ptr<scalar_t>(), a.weight.data_ptr<scalar_t>(),
                    a.bias.defined() ? a.bias.data_ptr<scalar_t>() : nullptr, a.nbr.data_ptr<int32_t>(), order,
                    a.out.data_ptr<scalar_t>(), n_out, K, cin, cout, a.reverse, tiles);
}

template <typename scalar_t, int BN>
void launch_forward_mma(const ForwardArgs& a, const int32_t* order) {
  const int64_t n_out = a.nbr.size(0), K = a.nbr.size(1), cin = a.weight.size(1), cout = a.weight.size(2);
  const int64_t tiles = (n_out + kBM - 1) / kBM;
  const dim3 grid(grid_x(tiles), (unsigned int)((cout + BN - 1) / BN));
  constexpr int64_t smem = forward_mma_smem<scalar_t, BN>();
  SGN_LAUNCH_CONFIG((implicit_forward_mma_kernel<scalar_t, BN>), grid, dim3(128), smem, a.x.data_ptr<scalar_t>(),
                    a.weight.data_ptr<scalar_t>(), a.bias.defined() ? a.bias.data_ptr<scalar_t>() : nullptr,
                    a.nbr.data_ptr<int32_t>(), order, a.out.data_ptr<scalar_t>(), n_out, K, cin, cout, a.reverse,
                    tiles);
}

// The forward on FMA (float32 / float64) or tensor cores (float16 / bfloat16 / tf32), by tile width.
template <typename scalar_t>
void forward_fma(const ForwardArgs& a, const int32_t* order) {
  const int64_t cout = a.weight.size(2);
  if (cout <= 16)
    launch_forward_fma<scalar_t, 16>(a, order);
  else if (cout <= 32)
    launch_forward_fma<scalar_t, 32>(a, order);
  else
    launch_forward_fma<scalar_t, 64>(a, order);
}

template <typename scalar_t>
void forward_mma(const ForwardArgs& a, const int32_t* order) {
  if (a.weight.size(2) <= 32)
    launch_forward_mma<scalar_t, 32>(a, order);
  else
    launch_forward_mma<scalar_t, 64>(a, order);
}

struct WgradArgs {
  const at::Tensor &x, &grad_out, &nbr;
  at::Tensor& partial;
  int64_t chunk_rows, n_chunks;
};

template <typename scalar_t>
void wgrad_fma(const WgradArgs& a) {
  const int64_t n_out = a.nbr.size(0), K = a.nbr.size(1), cin = a.x.size(1), cout = a.grad_out.size(1);
  const int64_t tiles_c = (cout + 31) / 32, tiles = (cin + 31) / 32 * tiles_c;
  SGN_LAUNCH_CONFIG((implicit_wgrad_fma_kernel<scalar_t>), dim3(grid_x(tiles), (unsigned int)K, (unsigned int)a.n_chunks),
                    dim3(64), 0, a.x.data_ptr<scalar_t>(), a.grad_out.data_ptr<scalar_t>(), a.nbr.data_ptr<int32_t>(),
                    a.partial.data_ptr<at::opmath_type<scalar_t>>(), n_out, K, cin, cout, a.chunk_rows, tiles_c, tiles);
}

template <typename scalar_t>
void wgrad_mma(const WgradArgs& a) {
  const int64_t n_out = a.nbr.size(0), K = a.nbr.size(1), cin = a.x.size(1), cout = a.grad_out.size(1);
  const int64_t tiles_c = (cout + 63) / 64, tiles = (cin + 63) / 64 * tiles_c;
  constexpr int64_t smem = wgrad_mma_smem<scalar_t>();
  SGN_LAUNCH_CONFIG((implicit_wgrad_mma_kernel<scalar_t>), dim3(grid_x(tiles), (unsigned int)K, (unsigned int)a.n_chunks),
                    dim3(128), smem, a.x.data_ptr<scalar_t>(), a.grad_out.data_ptr<scalar_t>(), a.nbr.data_ptr<int32_t>(),
                    a.partial.data_ptr<float>(), n_out, K, cin, cout, a.chunk_rows, tiles_c, tiles);
}

// (no FMA kernels for 16-bit values, no tensor cores for float64: never dispatched there)
template <>
void forward_fma<at::Half>(const ForwardArgs&, const int32_t*) { TORCH_CHECK(false, "sgn: no FMA implicit GEMM for float16"); }
template <>
void forward_fma<at::BFloat16>(const ForwardArgs&, const int32_t*) { TORCH_CHECK(false, "sgn: no FMA implicit GEMM for bfloat16"); }
template <>
void forward_mma<double>(const ForwardArgs&, const int32_t*) { TORCH_CHECK(false, "sgn: no tensor-core implicit GEMM for float64"); }
template <>
void wgrad_fma<at::Half>(const WgradArgs&) { TORCH_CHECK(false, "sgn: no FMA implicit GEMM for float16"); }
template <>
void wgrad_fma<at::BFloat16>(const WgradArgs&) { TORCH_CHECK(false, "sgn: no FMA implicit GEMM for bfloat16"); }
template <>
void wgrad_mma<double>(const WgradArgs&) { TORCH_CHECK(false, "sgn: no tensor-core implicit GEMM for float64"); }

}  // namespace

bool cuda_tensor_cores() {
#ifdef SGN_CUDA_SIM
  return true;  // the simulation's WMMA (tests/cuda_sim/shim/mma.h)
#else
  return at::cuda::getCurrentDeviceProperties()->major >= 8;
#endif
}

at::Tensor implicit_conv_forward(const at::Tensor& x, const at::Tensor& weight, const at::Tensor& bias,
                                 const at::Tensor& nbr, bool reverse) {
  const int64_t n_out = nbr.size(0), K = nbr.size(1), cin = weight.size(1), cout = weight.size(2);
  auto out = at::empty({n_out, cout}, x.options());
  if (n_out == 0 || cout == 0) return out;
  if (cin == 0 || K == 0) return bias.defined() ? out.copy_(bias.expand({n_out, cout})) : out.zero_();
  const at::Tensor order = K > 1 && n_out >= implicit_sort_rows() ? rows_by_offset_mask(nbr) : at::Tensor();
  const int32_t* ord = order.defined() ? order.data_ptr<int32_t>() : nullptr;
  const ForwardArgs a{x, weight, bias, nbr, reverse, out};
  const auto st = x.scalar_type();
  const bool fma = st == at::kDouble || (st == at::kFloat && !use_tf32());
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, st, "sgn_implicit_forward", [&] {
    if (fma)
      forward_fma<scalar_t>(a, ord);
    else
      forward_mma<scalar_t>(a, ord);
  });
  return out;
}

at::Tensor implicit_conv_weight_grad(const at::Tensor& x, const at::Tensor& grad_out, const at::Tensor& nbr) {
  const int64_t n_out = nbr.size(0), K = nbr.size(1), cin = x.size(1), cout = grad_out.size(1);
  auto gw = at::zeros({K, cin, cout}, x.options());
  const int64_t wsize = K * cin * cout;
  if (n_out == 0 || wsize == 0) return gw;
  const int64_t chunk_rows = implicit_wgrad_chunk_rows(n_out, wsize);
  const int64_t n_chunks = (n_out + chunk_rows - 1) / chunk_rows;
  const auto st = x.scalar_type();
  const bool fma = st == at::kDouble || (st == at::kFloat && !use_tf32());
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, st, "sgn_implicit_weight_grad", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    auto partial = at::empty({n_chunks * wsize}, x.options().dtype(c10::CppTypeToScalarType<acc_t>::value));
    const WgradArgs a{x, grad_out, nbr, partial, chunk_rows, n_chunks};
    if (fma)
      wgrad_fma<scalar_t>(a);
    else
      wgrad_mma<scalar_t>(a);
    SGN_LAUNCH((implicit_sum_partials_kernel<scalar_t, acc_t>), wsize, partial.data_ptr<acc_t>(),
               gw.data_ptr<scalar_t>(), n_chunks, wsize);
  });
  return gw;
}

}  // namespace sgn
