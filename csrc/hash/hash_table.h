// The CPU coordinate hash table: the shared probing (common/hash_probe.h) with GCC atomics.
// Inserts are lock-free, so tables are built in parallel; the set of stored keys never
// depends on thread count, only slot positions may.
#pragma once

#include <ATen/ATen.h>

#include <cstdint>
#include <vector>

#include "common/hash_probe.h"

namespace sgn {

struct CpuAtomics {
  static inline int64_t load(int64_t* p) { return __atomic_load_n(p, __ATOMIC_RELAXED); }
  static inline int64_t cas(int64_t* p, int64_t expected, int64_t desired) {
    __atomic_compare_exchange_n(p, &expected, desired, false, __ATOMIC_ACQ_REL, __ATOMIC_RELAXED);
    return expected;  // the previous value, whether or not the swap happened
  }
};

struct HashTable {
  int64_t* keys;   // [capacity]
  int32_t* vals;   // [capacity]
  uint64_t mask;

  // Inserts key -> val. Returns the slot; *existed is set when the key was already present
  // (the stored value is then left as it is).
  inline int64_t insert(int64_t key, int32_t val, bool* existed) {
    const int64_t s = probe_insert<CpuAtomics>(keys, mask, key, existed);
    if (!*existed) vals[s] = val;
    return s;
  }
  inline int64_t find_slot(int64_t key) const { return probe_find(keys, mask, key); }
  inline int32_t find(int64_t key) const {
    int64_t s = find_slot(key);
    return s < 0 ? -1 : vals[s];
  }
};

// Checks a requested capacity (0: the default for n keys) and returns it.
inline int64_t checked_capacity(int64_t n, int64_t capacity) {
  const int64_t cap = capacity > 0 ? capacity : table_capacity(n);
  TORCH_CHECK((cap & (cap - 1)) == 0, "sgn: hash table capacity must be a power of two, got ", cap);
  TORCH_CHECK(cap > n, "sgn: hash table capacity ", cap, " must exceed the number of keys ", n);
  return cap;
}

// Owns the storage of a table with capacity for n keys (capacity 0: default 2n rounded up).
struct OwnedHashTable {
  at::Tensor keys, vals;
  HashTable table;
  explicit OwnedHashTable(int64_t n, int64_t capacity = 0) {
    const int64_t cap = checked_capacity(n, capacity);
    keys = at::full({cap}, kEmptyKey, at::kLong);
    vals = at::full({cap}, -1, at::kInt);
    table = HashTable{keys.data_ptr<int64_t>(), vals.data_ptr<int32_t>(), (uint64_t)(cap - 1)};
  }
};

// Inserts keys[i] -> i for all i in parallel. Returns the smallest row whose key was already
// present (a duplicate), or -1.
int64_t insert_rows(HashTable& t, const int64_t* keys, int64_t n);

// Sorted distinct values of keys (entries < 0 are skipped), via a hash set and a radix sort.
std::vector<int64_t> sorted_unique(const int64_t* keys, int64_t n, int64_t max_key);

// LSD radix sort of non-negative keys < max_key, carrying a payload.
void radix_sort_pairs(std::vector<int64_t>& keys, std::vector<int64_t>& payload, int64_t max_key);

}  // namespace sgn
