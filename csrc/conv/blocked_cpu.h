// Register-blocked float32 kernels for the convolution's GEMM-sized cases (algo 5), the
// gather fused into the GEMM: no copies of the gathered rows, no BLAS call per offset.
//
//   forward: out rows in fixed tiles; per offset, the tile's active pairs in blocks of MR
//     rows x NV vectors, accumulated over Cin in registers, then added to the tile's rows
//     (each row's offsets in order k = 0 .. K-1).
//   weight gradient: the map's pairs grouped by offset once; gw[k] in blocks of MR input
//     channels x NV vectors of outputs, each summed in registers over the offset's pairs in
//     row order, 64 pairs at a time (their rows packed into panels first). Work items are
//     (offset, channel group). Every element of gw has one fixed reduction order, so the
//     result is the same for any thread count, without per-chunk partial sums.
//
// Vectors are GCC vector extensions of W floats (8: AVX2, 16: AVX-512); the kernels are
// compiled per ISA (SGN_BLOCKED_VARIANT) and picked at run time.
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <vector>

#include "common/vec_cpu.h"

namespace sgn {
namespace blocked {

// acc rows dst[r] (at column c0) += sum_ci src[r][ci] * w[ci, c0 ..]; w row stride ldw.
template <int W, int MR, int NV>
inline __attribute__((always_inline)) void fwd_block(const float* const* src, float* const* dst, const float* w,
                                                     int64_t cin, int64_t ldw) {
  using V = typename VecOf<W>::type;
  V acc[MR][NV];
  for (int r = 0; r < MR; ++r)
    for (int v = 0; v < NV; ++v) acc[r][v] = V{};
  for (int64_t ci = 0; ci < cin; ++ci) {
    V wv[NV];
    for (int v = 0; v < NV; ++v) wv[v] = loadv<W>(w + ci * ldw + W * v);
    for (int r = 0; r < MR; ++r) {
      const float xv = src[r][ci];
      for (int v = 0; v < NV; ++v) acc[r][v] += xv * wv[v];
    }
  }
  for (int r = 0; r < MR; ++r)
    for (int v = 0; v < NV; ++v) storev<W>(dst[r] + W * v, loadv<W>(dst[r] + W * v) + acc[r][v]);
}

// gw rows r < MR (row stride ldg) += sum_p xp[p * ldx + r] * gp[p * ldgp ..]: the pairs'
// input rows and output-gradient rows packed into panels (fixed strides, no pointer loads).
template <int W, int MR, int NV>
inline __attribute__((always_inline)) void wgrad_block(const float* xp, int64_t ldx, const float* gp, int64_t ldgp,
                                                       int64_t np, float* gw, int64_t ldg) {
  using V = typename VecOf<W>::type;
  V acc[MR][NV];
  for (int r = 0; r < MR; ++r)
    for (int v = 0; v < NV; ++v) acc[r][v] = V{};
  for (int64_t p = 0; p < np; ++p) {
    V gv[NV];
    for (int v = 0; v < NV; ++v) gv[v] = loadv<W>(gp + p * ldgp + W * v);
    const float* xr = xp + p * ldx;
    for (int r = 0; r < MR; ++r)
      for (int v = 0; v < NV; ++v) acc[r][v] += xr[r] * gv[v];
  }
  for (int r = 0; r < MR; ++r)
    for (int v = 0; v < NV; ++v) storev<W>(gw + r * ldg + W * v, loadv<W>(gw + r * ldg + W * v) + acc[r][v]);
}

using fwd_fn = void (*)(const float* const*, float* const*, const float*, int64_t, int64_t);
using wgrad_fn = void (*)(const float*, int64_t, const float*, int64_t, int64_t, float*, int64_t);

// One ISA's kernels: W floats per vector, blocks of up to MR rows x NV vectors.
struct Kernels {
  int W = 0, MR = 0, NV = 0;
  fwd_fn fwd[8][4] = {};    // [rows - 1][vectors - 1]
  wgrad_fn wgrad[8][4] = {};
};

template <template <int, int> class Fn, int MR, int NV, typename T>
void fill_row(T (&row)[4]) {
  row[NV - 1] = Fn<MR, NV>::get();
  if constexpr (NV > 1) fill_row<Fn, MR, NV - 1>(row);
}
template <template <int, int> class Fn, int MR, int NV, typename T>
void fill_table(T (&table)[8][4]) {
  fill_row<Fn, MR, NV>(table[MR - 1]);
  if constexpr (MR > 1) fill_table<Fn, MR - 1, NV>(table);
}

// The blocked kernels this CPU runs (AVX-512 or AVX2 + FMA), or null.
const Kernels* kernels();

inline bool usable(int64_t cout) {
  const Kernels* k = kernels();
  return k && cout > 0 && cout % k->W == 0;
}

constexpr int64_t kTileRows = 256;  // forward: output rows per tile
constexpr int64_t kPairChunk = 64;  // weight gradient: pairs per pass (their rows stay in L1 across blocks)
constexpr int64_t kGroupBlocks = 4;  // weight gradient: the fewest MR-channel blocks per work item

// out [n_out, cout] = bias + sum_k x[nbr[:, k']] @ w[k] (k' = K-1-k when reverse), in tiles.
template <typename ParallelFor>
void forward(const Kernels& kr, const float* x, const float* w, const float* bias, const int32_t* nbr, float* out,
             int64_t n_out, int64_t K, int64_t cin, int64_t cout, bool reverse, const ParallelFor& parallel_for) {
  const int64_t cols = kr.W * kr.NV, n_tiles = (n_out + kTileRows - 1) / kTileRows;
  parallel_for(n_tiles, [&](int64_t tile) {
    const int64_t r0 = tile * kTileRows, nr = std::min(kTileRows, n_out - r0);
    float* o = out + r0 * cout;
    for (int64_t r = 0; r < nr; ++r)
      for (int64_t c = 0; c < cout; ++c) o[r * cout + c] = bias ? bias[c] : 0.f;
    const float* src[kTileRows];
    float* dst[kTileRows];
    int32_t rows[kTileRows];
    for (int64_t k = 0; k < K; ++k) {
      const int64_t col = reverse ? K - 1 - k : k;
      int64_t cnt = 0;
      for (int64_t r = 0; r < nr; ++r) {
        const int32_t j = nbr[(r0 + r) * K + col];
        if (j < 0) continue;
        src[cnt] = x + (int64_t)j * cin;
        rows[cnt++] = (int32_t)r;
      }
      const float* wk = w + k * cin * cout;
      for (int64_t c0 = 0; c0 < cout; c0 += cols) {
        const int64_t nv = std::min<int64_t>(kr.NV, (cout - c0) / kr.W);
        for (int64_t p = 0; p < cnt; ++p) dst[p] = o + rows[p] * cout + c0;
        for (int64_t p = 0; p < cnt; p += kr.MR) {
          const int64_t m = std::min<int64_t>(kr.MR, cnt - p);
          kr.fwd[m - 1][nv - 1](src + p, dst + p, wk + c0, cin, cout);
        }
      }
    }
  });
}

// The map's pairs grouped by offset, each group in row order: offset k's pairs are
// (rows[p], cols[p]) for p in [start[k], start[k + 1]).
struct PairLists {
  std::vector<int64_t> start;
  std::vector<int32_t> rows, cols;
};

inline PairLists pair_lists(const int32_t* nbr, int64_t n_out, int64_t K) {
  PairLists pl;
  pl.start.assign(K + 1, 0);
  for (int64_t i = 0; i < n_out; ++i)
    for (int64_t k = 0; k < K; ++k) pl.start[k + 1] += nbr[i * K + k] >= 0;
  for (int64_t k = 0; k < K; ++k) pl.start[k + 1] += pl.start[k];
  pl.rows.resize(pl.start[K]);
  pl.cols.resize(pl.start[K]);
  std::vector<int64_t> fill(pl.start.begin(), pl.start.end() - 1);
  for (int64_t i = 0; i < n_out; ++i)
    for (int64_t k = 0; k < K; ++k) {
      const int32_t j = nbr[i * K + k];
      if (j < 0) continue;
      pl.rows[fill[k]] = (int32_t)i;
      pl.cols[fill[k]++] = j;
    }
  return pl;
}

// gw [K, cin, cout] += sum_i x[nbr[i, k]]^T g[i], into a zeroed gw (the caller's at::zeros). Work
// items are (offset, channel group); the channel groups only split the work
// (each gw element is summed over its offset's pairs in row order whatever the grouping).
template <typename ParallelFor>
void weight_grad(const Kernels& kr, const float* x, const float* g, const int32_t* nbr, float* gw, int64_t n_out,
                 int64_t K, int64_t cin, int64_t cout, int64_t threads, const ParallelFor& parallel_for) {
  const int64_t MR = kr.MR, cols = kr.W * kr.NV;
  const int64_t n_blocks = (cin + MR - 1) / MR;
  // enough items for the threads, but channel groups of at least kGroupBlocks blocks
  int64_t n_groups = 1;
  while (K * n_groups < 4 * threads && n_blocks / (2 * n_groups) >= kGroupBlocks) n_groups *= 2;
  const int64_t group_blocks = (n_blocks + n_groups - 1) / n_groups;
  const PairLists pl = pair_lists(nbr, n_out, K);
  parallel_for(K * n_groups, [&](int64_t item) {
    const int64_t k = item / n_groups, grp = item % n_groups;
    const int64_t b0 = grp * group_blocks, b1 = std::min(n_blocks, b0 + group_blocks);
    if (b0 >= b1) return;
    // the chunk's input rows (the group's channels) and output-gradient rows, packed
    const int64_t ci0 = b0 * MR, gc = std::min(cin, b1 * MR) - ci0;
    std::vector<float> xpanel(kPairChunk * gc), gpanel(kPairChunk * cout);
    for (int64_t p0 = pl.start[k]; p0 < pl.start[k + 1]; p0 += kPairChunk) {
      const int64_t np = std::min(kPairChunk, pl.start[k + 1] - p0);
      for (int64_t p = 0; p < np; ++p) {
        std::memcpy(xpanel.data() + p * gc, x + (int64_t)pl.cols[p0 + p] * cin + ci0, sizeof(float) * gc);
        std::memcpy(gpanel.data() + p * cout, g + (int64_t)pl.rows[p0 + p] * cout, sizeof(float) * cout);
      }
      for (int64_t c0 = 0; c0 < cout; c0 += cols) {
        const int64_t nv = std::min(cols, cout - c0) / kr.W;
        for (int64_t b = b0; b < b1; ++b) {
          const int64_t m = std::min(MR, cin - b * MR);
          kr.wgrad[m - 1][nv - 1](xpanel.data() + (b * MR - ci0), gc, gpanel.data() + c0, cout, np,
                                  gw + (k * cin + b * MR) * cout + c0, cout);
        }
      }
    }
  });
}

}  // namespace blocked
}  // namespace sgn
