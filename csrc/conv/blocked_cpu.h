// Register-blocked float32 kernels for the CPU convolution (algo 5, and what auto picks for
// float32 convs whose Cout is a multiple of the vector width), the gather fused into the GEMM:
// no copies of the gathered rows, no BLAS call per offset.
//
//   forward: out rows in fixed tiles; each tile's map rows are sorted into one list of active
//     pairs per offset (a bit mask of each row's active offsets, walked bit by bit: no branch
//     per (row, offset) to mispredict); per offset, the list in blocks of MR rows x NV vectors,
//     accumulated over Cin in registers, then added to the tile's rows (each row's offsets in
//     order k = 0 .. K-1, so its sum has one order whatever the blocking).
//   weight gradient: the map's pairs grouped by offset once (in parallel over fixed row chunks,
//     each offset's pairs in row order); gw[k] in blocks of MR input channels x NV vectors of
//     outputs, each summed in registers over the offset's pairs in row order, 64 pairs at a time.
//     Work items are (set of offsets, channel group), and an item walks the map's row chunks in
//     order, each chunk's pairs of every offset of its set, so the chunk's rows of x and g are
//     read from cache by all of them (one offset per item read all of x and g once per offset:
//     10-20 % slower at one thread); one set per thread, balanced by pair count, or where a few
//     offsets cannot be balanced (3 of a k3 s2 conv along one axis) every offset and an equal
//     share of the channels per thread. Every element of gw has one fixed reduction order, so
//     the result is the same for any thread count and any grouping, without partial sums.
//
// MR depends on NV (narrow convs get taller blocks: more independent accumulators, each
// weight or gradient vector used by more rows). Vectors are GCC vector extensions of W floats
// (8: AVX2, 16: AVX-512); the kernels are compiled per ISA (SGN_BLOCKED_VARIANT) and picked at
// run time.
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <memory>
#include <vector>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "common/vec_cpu.h"

namespace sgn {
namespace blocked {

// out rows o + rs[r] * ldo (r < MR) += x[js[r]] @ w, w [cin, NV * W] with row stride ldw.
template <int W, int MR, int NV>
inline __attribute__((always_inline)) void fwd_block(const float* x, int64_t ldx, const int32_t* js,
                                                     const int32_t* rs, float* o, int64_t ldo, const float* w,
                                                     int64_t cin, int64_t ldw) {
  using V = typename VecOf<W>::type;
  V acc[MR][NV];
  const float* src[MR];
  for (int r = 0; r < MR; ++r) src[r] = x + (int64_t)js[r] * ldx;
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
  for (int r = 0; r < MR; ++r) {
    float* d = o + (int64_t)rs[r] * ldo;
    for (int v = 0; v < NV; ++v) storev<W>(d + W * v, loadv<W>(d + W * v) + acc[r][v]);
  }
}

// gw rows r < MR (row stride ldw) += sum_p x[cols[p], r] * g[rows[p], 0 .. NV * W): the pairs'
// rows read in place (x and g already offset to the block's first channel / column).
template <int W, int MR, int NV>
inline __attribute__((always_inline)) void wgrad_block(const float* x, int64_t ldx, const float* g, int64_t ldg,
                                                       const int32_t* cols, const int32_t* rows, int64_t np,
                                                       float* gw, int64_t ldw) {
  using V = typename VecOf<W>::type;
  V acc[MR][NV];
  for (int r = 0; r < MR; ++r)
    for (int v = 0; v < NV; ++v) acc[r][v] = V{};
  for (int64_t p = 0; p < np; ++p) {
    const float* xr = x + (int64_t)cols[p] * ldx;
    const float* gr = g + (int64_t)rows[p] * ldg;
    V gv[NV];
    for (int v = 0; v < NV; ++v) gv[v] = loadv<W>(gr + W * v);
    for (int r = 0; r < MR; ++r)
      for (int v = 0; v < NV; ++v) acc[r][v] += xr[r] * gv[v];
  }
  for (int r = 0; r < MR; ++r)
    for (int v = 0; v < NV; ++v) storev<W>(gw + r * ldw + W * v, loadv<W>(gw + r * ldw + W * v) + acc[r][v]);
}

using fwd_fn = void (*)(const float*, int64_t, const int32_t*, const int32_t*, float*, int64_t, const float*, int64_t,
                        int64_t);
using wgrad_fn = void (*)(const float*, int64_t, const float*, int64_t, const int32_t*, const int32_t*, int64_t,
                          float*, int64_t);

constexpr int kMaxMR = 16, kMaxNV = 4;

// One ISA's kernels: W floats per vector, column blocks of up to NV vectors, blocks of up to
// fwd_mr[nv - 1] (forward) / wgrad_mr[nv - 1] (weight gradient) rows for nv vectors.
struct Kernels {
  int W = 0, NV = 0;
  int fwd_mr[kMaxNV] = {}, wgrad_mr[kMaxNV] = {};
  fwd_fn fwd[kMaxMR][kMaxNV] = {};  // [rows - 1][vectors - 1]
  wgrad_fn wgrad[kMaxMR][kMaxNV] = {};
};

// table[m - 1][NV - 1] = Fn<m, NV>::get() for m = 1 .. MR
template <template <int, int> class Fn, int MR, int NV, typename T>
void fill_column(T (&table)[kMaxMR][kMaxNV]) {
  table[MR - 1][NV - 1] = Fn<MR, NV>::get();
  if constexpr (MR > 1) fill_column<Fn, MR - 1, NV>(table);
}

// The blocked kernels this CPU runs (AVX-512 or AVX2 + FMA), or null.
const Kernels* kernels();

inline bool usable(int64_t cout) {
  const Kernels* k = kernels();
  return k && cout > 0 && cout % k->W == 0;
}

constexpr int64_t kPairChunk = 64;   // weight gradient: pairs per pass (their rows stay in cache across blocks)
constexpr int64_t kListRows = 512;   // weight gradient: map rows per chunk (list build, and the walk's cache window)

// Output rows per forward tile: 512, fewer for large kernels (the tile's lists hold K x rows), and
// fewer for small convs so that each thread gets several tiles (tiles only split the rows: a
// row's sum has the same order whatever its tile).
inline int64_t tile_rows(int64_t K, int64_t n_out, int64_t threads) {
  int64_t t = std::max<int64_t>(64, std::min<int64_t>(512, 16384 / K));
  while (t > 64 && n_out < 8 * threads * t) t /= 2;
  return t;
}

// Bit c of the result: row[c] >= 0, for c < n <= 64 (SSE2: four entries per compare, the
// sign bits gathered by movmskps).
inline __attribute__((always_inline)) uint64_t active_bits(const int32_t* row, int64_t n) {
  uint64_t bits = 0;
  int64_t c = 0;
#if defined(__SSE2__)
  const __m128i minus1 = _mm_set1_epi32(-1);
  for (; c + 4 <= n; c += 4) {
    const __m128i v = _mm_loadu_si128(reinterpret_cast<const __m128i*>(row + c));
    bits |= (uint64_t)_mm_movemask_ps(_mm_castsi128_ps(_mm_cmpgt_epi32(v, minus1))) << c;
  }
#endif
  for (; c < n; ++c) bits |= (uint64_t)(row[c] >= 0) << c;
  return bits;
}

// Calls f(c, j) for the active entries j = row[c] >= 0 of one map row, c ascending: a bit mask of
// the active columns built without branches, then walked bit by bit.
template <typename F>
inline __attribute__((always_inline)) void for_each_active(const int32_t* row, int64_t K, const F& f) {
  for (int64_t c0 = 0; c0 < K; c0 += 64) {
    uint64_t bits = active_bits(row + c0, std::min<int64_t>(64, K - c0));
    while (bits) {
      const int64_t c = c0 + __builtin_ctzll(bits);
      bits &= bits - 1;
      f(c, row[c]);
    }
  }
}

// out [n_out, cout] = bias + sum_k x[nbr[:, k']] @ w[k] (k' = K-1-k when reverse), in tiles (threads: how
// many will run them).
template <typename ParallelFor>
void forward(const Kernels& kr, const float* x, const float* w, const float* bias, const int32_t* nbr, float* out,
             int64_t n_out, int64_t K, int64_t cin, int64_t cout, bool reverse, int64_t threads,
             const ParallelFor& parallel_for) {
  const int64_t cols = kr.W * kr.NV, T = tile_rows(K, n_out, threads), n_tiles = (n_out + T - 1) / T;
  parallel_for(n_tiles, [&](int64_t tile) {
    thread_local std::vector<int32_t> js, rs, cnt;
    js.resize(K * T), rs.resize(K * T), cnt.assign(K, 0);
    const int64_t r0 = tile * T, nr = std::min(T, n_out - r0);
    float* o = out + r0 * cout;
    for (int64_t r = 0; r < nr; ++r)
      for (int64_t c = 0; c < cout; ++c) o[r * cout + c] = bias ? bias[c] : 0.f;
    int32_t* jp = js.data();
    int32_t* rp = rs.data();
    int32_t* np = cnt.data();
    for (int64_t r = 0; r < nr; ++r)
      for_each_active(nbr + (r0 + r) * K, K, [&](int64_t c, int32_t j) {
        const int64_t k = reverse ? K - 1 - c : c;
        const int32_t n = np[k]++;
        jp[k * T + n] = j;
        rp[k * T + n] = (int32_t)r;
      });
    for (int64_t k = 0; k < K; ++k) {
      const int64_t n = np[k];
      if (n == 0) continue;
      const float* wk = w + k * cin * cout;
      for (int64_t c0 = 0; c0 < cout; c0 += cols) {
        const int64_t nv = std::min<int64_t>(kr.NV, (cout - c0) / kr.W);
        const int64_t MR = kr.fwd_mr[nv - 1];
        for (int64_t p = 0; p < n; p += MR) {
          const int64_t m = std::min(MR, n - p);
          kr.fwd[m - 1][nv - 1](x, cin, jp + k * T + p, rp + k * T + p, o + c0, cout, wk + c0, cin, cout);
        }
      }
    }
  });
}

// The map's pairs grouped by offset, each group in row order: offset k's pairs are
// (rows[p], cols[p]) for p in [start[k], start[k + 1]); those of the map rows of chunk ch
// (kListRows rows each) end at end[ch * K + k] (and begin where chunk ch - 1's end).
struct PairLists {
  std::vector<int64_t> start, end;
  std::unique_ptr<int32_t[]> rows, cols;  // default-initialised: the fill writes every entry
  int64_t n_chunks = 0;
};

// Built over fixed chunks of kListRows map rows (counts, then each chunk's place in each
// offset's list, then the fill): the lists do not depend on the thread count.
template <typename ParallelFor>
PairLists pair_lists(const int32_t* nbr, int64_t n_out, int64_t K, const ParallelFor& parallel_for) {
  PairLists pl;
  const int64_t n_chunks = pl.n_chunks = (n_out + kListRows - 1) / kListRows;
  std::vector<int64_t>& pos = pl.end;  // counts, then each chunk's first slot, then its end, per offset
  pos.assign(n_chunks * K, 0);
  parallel_for(n_chunks, [&](int64_t ch) {
    thread_local std::vector<int32_t> cnt;  // int32 lanes: the compare-and-add loop vectorises
    cnt.assign(K, 0);
    int32_t* cp = cnt.data();
    for (int64_t i = ch * kListRows, e = std::min(n_out, i + kListRows); i < e; ++i) {
      const int32_t* row = nbr + i * K;
      for (int64_t c = 0; c < K; ++c) cp[c] += row[c] >= 0;
    }
    std::copy(cp, cp + K, pos.data() + ch * K);
  });
  pl.start.assign(K + 1, 0);
  int64_t total = 0;
  for (int64_t k = 0; k < K; ++k) {
    pl.start[k] = total;
    for (int64_t ch = 0; ch < n_chunks; ++ch) {
      const int64_t c = pos[ch * K + k];
      pos[ch * K + k] = total;
      total += c;
    }
  }
  pl.start[K] = total;
  pl.rows.reset(new int32_t[total]);  // no zero fill in one thread: the fill below writes every entry
  pl.cols.reset(new int32_t[total]);
  int32_t* rows = pl.rows.get();
  int32_t* cols = pl.cols.get();
  parallel_for(n_chunks, [&](int64_t ch) {
    int64_t* fill = pos.data() + ch * K;
    for (int64_t i = ch * kListRows, e = std::min(n_out, i + kListRows); i < e; ++i)
      for_each_active(nbr + i * K, K, [&](int64_t c, int32_t j) {
        const int64_t f = fill[c]++;
        rows[f] = (int32_t)i;
        cols[f] = j;
      });
  });
  return pl;
}

// The offsets 0 .. K-1 in sets of about equal pair counts (the largest offset first into the
// lightest of n_sets sets, ties to the lower set; deterministic), each set's offsets ascending,
// the heaviest set first; empty sets dropped.
struct OffsetSets {
  std::vector<std::vector<int64_t>> sets;
  std::vector<int64_t> loads;  // each set's pairs
  // whether there are at least `threads` sets and the heaviest holds at most 10 % more pairs
  // than an equal share of `threads`
  bool balanced(int64_t threads) const {
    int64_t total = 0;
    for (int64_t l : loads) total += l;
    return (int64_t)sets.size() >= threads && !loads.empty() && loads[0] * threads * 10 <= total * 11;
  }
};

inline OffsetSets offset_sets(const std::vector<int64_t>& start, int64_t K, int64_t n_sets) {
  std::vector<int64_t> by_size(K);
  for (int64_t k = 0; k < K; ++k) by_size[k] = k;
  auto size = [&](int64_t k) { return start[k + 1] - start[k]; };
  std::stable_sort(by_size.begin(), by_size.end(), [&](int64_t a, int64_t b) { return size(a) > size(b); });
  std::vector<std::vector<int64_t>> sets(n_sets);
  std::vector<int64_t> load(n_sets, 0);
  for (int64_t k : by_size) {
    const int64_t s = std::min_element(load.begin(), load.end()) - load.begin();
    sets[s].push_back(k);
    load[s] += size(k);
  }
  std::vector<int64_t> order(n_sets);
  for (int64_t s = 0; s < n_sets; ++s) order[s] = s;
  std::stable_sort(order.begin(), order.end(), [&](int64_t a, int64_t b) { return load[a] > load[b]; });
  OffsetSets out;
  for (int64_t s : order)
    if (!sets[s].empty()) {
      std::sort(sets[s].begin(), sets[s].end());
      out.sets.push_back(std::move(sets[s]));
      out.loads.push_back(load[s]);
    }
  return out;
}

// gw [K, cin, cout] += sum_i x[nbr[i, k]]^T g[i], into a zeroed gw (the caller's at::zeros). Work
// items are (set of offsets, channel group), the heaviest first (the threads take items as they
// free up); an item walks the row chunks in order and, in each, every offset of its set from
// where it stopped: 64-pair blocks from start[k] on, whichever chunk they begin in, so neither the
// sets, the channel groups nor the chunks change a sum (each gw element is summed over its
// offset's pairs in row order, 64 at a time, in one order).
template <typename ParallelFor>
void weight_grad(const Kernels& kr, const float* x, const float* g, const int32_t* nbr, float* gw, int64_t n_out,
                 int64_t K, int64_t cin, int64_t cout, int64_t threads, const ParallelFor& parallel_for) {
  const int64_t cols = kr.W * kr.NV;
  const PairLists pl = pair_lists(nbr, n_out, K, parallel_for);
  // One split rule. A set of offsets per thread when the sets balance (each thread one pass over
  // x and g: more sets, more passes, and at two threads no faster). Where they do not (a k3 s2
  // conv along one axis has 3 offsets of unequal sizes; a 1x1 conv has one), every thread takes
  // all the offsets and an equal share of the channels (multiples of 4: partial MR blocks), if
  // the shares are worth splitting; else the sets as they are.
  OffsetSets os = offset_sets(pl.start, K, std::min<int64_t>(K, std::max<int64_t>(threads, 1)));
  int64_t n_groups = 1, group_ch = cin;
  if (threads > 1 && cin >= 8 * threads && !os.balanced(threads)) {
    os = offset_sets(pl.start, K, 1);
    n_groups = threads;
    group_ch = ((cin + threads - 1) / threads + 3) / 4 * 4;
  }
  const std::vector<std::vector<int64_t>>& sets = os.sets;
  const int64_t n_items = (int64_t)sets.size() * n_groups;
  parallel_for(n_items, [&](int64_t item) {
    const std::vector<int64_t>& set = sets[item / n_groups];
    const int64_t grp = item % n_groups;
    const int64_t ci0 = grp * group_ch, ci1 = std::min(cin, ci0 + group_ch);
    if (ci0 >= ci1) return;
    thread_local std::vector<int64_t> next;  // per offset of the set: its next block's first pair
    next.resize(set.size());
    for (size_t s = 0; s < set.size(); ++s) next[s] = pl.start[set[s]];
    for (int64_t ch = 0; ch < pl.n_chunks; ++ch)
      for (size_t s = 0; s < set.size(); ++s) {
        const int64_t k = set[s], stop = pl.end[ch * K + k], last = pl.start[k + 1];
        for (int64_t& p0 = next[s]; p0 < stop; p0 += kPairChunk) {
          const int64_t np = std::min(kPairChunk, last - p0);
          const int32_t* rows = pl.rows.get() + p0;
          const int32_t* cls = pl.cols.get() + p0;
          for (int64_t c0 = 0; c0 < cout; c0 += cols) {
            const int64_t nv = std::min(cols, cout - c0) / kr.W;
            const int64_t MR = kr.wgrad_mr[nv - 1];
            for (int64_t ci = ci0; ci < ci1; ci += MR) {
              const int64_t m = std::min(MR, ci1 - ci);
              kr.wgrad[m - 1][nv - 1](x + ci, cin, g + c0, cout, cls, rows, np, gw + (k * cin + ci) * cout + c0,
                                      cout);
            }
          }
        }
      }
  });
}

}  // namespace blocked
}  // namespace sgn
