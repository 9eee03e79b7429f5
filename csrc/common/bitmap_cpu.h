// A set of grid keys as a bitmap over the grid (CPU): the set bits come out in key order
// without a sort, and a key's row among them is its rank (the set bits before it). Ranks are
// counted over fixed chunks of words in parallel, so nothing depends on the thread count.
#pragma once

#include <ATen/Parallel.h>

#include <algorithm>
#include <cstdint>
#include <vector>

namespace sgn {

constexpr int64_t kBitmapChunkWords = 1 << 12;  // words per parallel chunk

// rank[w] = the set bits of words 0 .. w-1; returns the number of set bits.
inline int64_t bitmap_ranks(const uint64_t* bw, int64_t n_words, std::vector<int64_t>& rank) {
  const int64_t n_chunks = (n_words + kBitmapChunkWords - 1) / kBitmapChunkWords;
  std::vector<int64_t> chunk_start(n_chunks + 1, 0);
  at::parallel_for(0, n_chunks, 1, [&](int64_t a, int64_t b) {
    for (int64_t ch = a; ch < b; ++ch) {
      int64_t t = 0;
      for (int64_t w = ch * kBitmapChunkWords, e = std::min(n_words, w + kBitmapChunkWords); w < e; ++w)
        t += __builtin_popcountll(bw[w]);
      chunk_start[ch + 1] = t;
    }
  });
  for (int64_t ch = 0; ch < n_chunks; ++ch) chunk_start[ch + 1] += chunk_start[ch];
  rank.resize(n_words);
  at::parallel_for(0, n_chunks, 1, [&](int64_t a, int64_t b) {
    for (int64_t ch = a; ch < b; ++ch) {
      int64_t t = chunk_start[ch];
      for (int64_t w = ch * kBitmapChunkWords, e = std::min(n_words, w + kBitmapChunkWords); w < e; ++w) {
        rank[w] = t;
        t += __builtin_popcountll(bw[w]);
      }
    }
  });
  return chunk_start[n_chunks];
}

// The row of a key whose bit is set.
inline int64_t bitmap_rank(const uint64_t* bw, const int64_t* rank, int64_t key) {
  return rank[key >> 6] + __builtin_popcountll(bw[key >> 6] & ((uint64_t(1) << (key & 63)) - 1));
}

// f(key, row) for every set bit, in parallel over chunks of words.
template <typename F>
void bitmap_for_each(const uint64_t* bw, const int64_t* rank, int64_t n_words, const F& f) {
  at::parallel_for(0, n_words, kBitmapChunkWords, [&](int64_t a, int64_t b) {
    for (int64_t w = a; w < b; ++w) {
      int64_t r = rank[w];
      for (uint64_t v = bw[w]; v; v &= v - 1) f(w * 64 + __builtin_ctzll(v), r++);
    }
  });
}

}  // namespace sgn
