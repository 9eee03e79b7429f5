// The open-addressing hash table's probing (linear probing, power-of-two capacity), one
// algorithm for both devices: the CPU and the CUDA table differ only in the atomics policy
// (`Atomics::load` and `Atomics::cas`) they instantiate it with.
// Keys are non-negative int64 grid keys; kEmptyKey marks an empty slot.
#pragma once

#include <cstdint>

#include "common/hd.h"

namespace sgn {

constexpr int64_t kEmptyKey = -1;

SGN_HD uint64_t mix_key(uint64_t k) {  // splitmix64 finalizer
  k ^= k >> 30; k *= 0xbf58476d1ce4e5b9ULL;
  k ^= k >> 27; k *= 0x94d049bb133111ebULL;
  return k ^ (k >> 31);
}

// Claims key's slot, or finds it already there. Returns the slot; *existed says which.
// The caller writes the slot's value after a claim (no reader runs during a build).
#ifdef __CUDACC__
#pragma nv_exec_check_disable
#endif
template <typename Atomics>
SGN_HD int64_t probe_insert(int64_t* keys, uint64_t mask, int64_t key, bool* existed) {
  uint64_t s = mix_key((uint64_t)key) & mask;
  while (true) {
    int64_t cur = Atomics::load(&keys[s]);
    if (cur == kEmptyKey) {
      cur = Atomics::cas(&keys[s], kEmptyKey, key);  // returns the previous value
      if (cur == kEmptyKey) {
        *existed = false;
        return (int64_t)s;
      }
    }
    if (cur == key) {
      *existed = true;
      return (int64_t)s;
    }
    s = (s + 1) & mask;
  }
}

// The slot holding key, or -1 (the table is complete: plain loads).
SGN_HD int64_t probe_find(const int64_t* keys, uint64_t mask, int64_t key) {
  uint64_t s = mix_key((uint64_t)key) & mask;
  while (true) {
    const int64_t cur = keys[s];
    if (cur == key) return (int64_t)s;
    if (cur == kEmptyKey) return -1;
    s = (s + 1) & mask;
  }
}

// Capacity for n keys: a power of two >= 2n (at least 16), so probes stay short.
SGN_HD int64_t table_capacity(int64_t n) {
  int64_t cap = 16;
  while (cap < 2 * n) cap <<= 1;
  return cap;
}

}  // namespace sgn
