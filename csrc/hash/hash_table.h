// Open-addressing coordinate hash table (linear probing, power-of-two capacity).
// Keys are non-negative int64 grid keys (see Grid in common.h); -1 marks an empty slot.
// Inserts are lock-free (compare-and-swap on the key), so tables are built in parallel;
// the set of stored keys never depends on thread count, only slot positions may.
#pragma once

#include <ATen/ATen.h>

#include <cstdint>
#include <vector>

namespace sgn {

constexpr int64_t kEmptyKey = -1;

inline int64_t table_capacity(int64_t n) {
  int64_t cap = 16;
  while (cap < 2 * n) cap <<= 1;
  return cap;
}

inline uint64_t mix_key(uint64_t k) {  // splitmix64 finalizer
  k ^= k >> 30; k *= 0xbf58476d1ce4e5b9ULL;
  k ^= k >> 27; k *= 0x94d049bb133111ebULL;
  return k ^ (k >> 31);
}

struct HashTable {
  int64_t* keys;   // [capacity]
  int32_t* vals;   // [capacity]
  uint64_t mask;

  // Inserts key -> val. Returns the slot; *existed is set when the key was already present
  // (the stored value is then left as it is).
  inline int64_t insert(int64_t key, int32_t val, bool* existed) {
    uint64_t s = mix_key((uint64_t)key) & mask;
    while (true) {
      int64_t cur = __atomic_load_n(&keys[s], __ATOMIC_RELAXED);
      if (cur == kEmptyKey) {
        int64_t expected = kEmptyKey;
        if (__atomic_compare_exchange_n(&keys[s], &expected, key, false, __ATOMIC_ACQ_REL, __ATOMIC_RELAXED)) {
          vals[s] = val;
          *existed = false;
          return (int64_t)s;
        }
        cur = expected;
      }
      if (cur == key) {
        *existed = true;
        return (int64_t)s;
      }
      s = (s + 1) & mask;
    }
  }

  inline int64_t find_slot(int64_t key) const {
    uint64_t s = mix_key((uint64_t)key) & mask;
    while (true) {
      int64_t cur = keys[s];
      if (cur == key) return (int64_t)s;
      if (cur == kEmptyKey) return -1;
      s = (s + 1) & mask;
    }
  }

  inline int32_t find(int64_t key) const {
    int64_t s = find_slot(key);
    return s < 0 ? -1 : vals[s];
  }
};

// Owns the storage of a table with capacity for n keys (capacity 0: default 2n rounded up).
struct OwnedHashTable {
  at::Tensor keys, vals;
  HashTable table;
  explicit OwnedHashTable(int64_t n, int64_t capacity = 0) {
    int64_t cap = capacity > 0 ? capacity : table_capacity(n);
    TORCH_CHECK((cap & (cap - 1)) == 0, "sgn: hash table capacity must be a power of two, got ", cap);
    TORCH_CHECK(cap > n, "sgn: hash table capacity ", cap, " must exceed the number of keys ", n);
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
