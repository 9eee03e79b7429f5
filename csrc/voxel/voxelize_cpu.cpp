// Hard voxelisation on the CPU: one sequential pass numbers the voxels by first point and fills
// them (the order is the definition); the coordinates and means after it run in parallel, each
// voxel written by one thread, so the result is the same for any thread count.
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <vector>

#include "common/hash_probe.h"
#include "voxel/voxelize.h"

namespace sgn {

namespace {

// The probing of hash_probe.h without atomics: the pass is one thread.
struct SerialAtomics {
  static inline int64_t load(int64_t* p) { return *p; }
  static inline int64_t cas(int64_t* p, int64_t expected, int64_t desired) {
    const int64_t cur = *p;
    if (cur == expected) *p = desired;
    return cur;
  }
};

// One pass over the points in input order: a point's voxel is found (or made, while fewer than
// max_voxels exist) in a hash table of the voxels' keys, and the point is copied into its slot.
// The table holds at most max_voxels keys (a key found after the cap is a dropped voxel), so it
// stays small; consecutive points of a scan often share a voxel, which skips the table.
template <typename T, typename V>
VoxelizeResult voxelize_impl(const at::Tensor& points, const VoxelGrid& g, int64_t max_voxels, int64_t P,
                             bool empty_mean, at::ScalarType vdtype) {
  const int64_t n = points.size(0), c = points.size(1);
  const T* pts = points.data_ptr<T>();
  const int64_t bound = std::min(n, max_voxels);  // voxels there can be
  auto point_voxel = at::empty({n}, points.options().dtype(at::kLong));
  int64_t* pv = point_voxel.data_ptr<int64_t>();
  auto voxels = at::empty({bound, P, c}, points.options().dtype(vdtype));
  V* vox = voxels.data_ptr<V>();
  std::vector<int64_t> voxel_keys;
  std::vector<int32_t> counts;
  voxel_keys.reserve(bound);
  counts.reserve(bound);
  const int64_t cap = table_capacity(bound);
  std::vector<int64_t> tkeys(cap, kEmptyKey);
  std::vector<int32_t> tvals(cap);
  const uint64_t mask = (uint64_t)(cap - 1);
  int64_t last_key = -1, last_voxel = -1;
  // the keys of a block of points first, their table slots prefetched, then the block in order:
  // the table's loads wait less (10-17 % on a KITTI-size scan)
  constexpr int64_t kBlock = 32;
  int64_t block_keys[kBlock];
  for (int64_t i = 0; i < n; ++i) {
    const int64_t b = i % kBlock;
    if (b == 0) {
      for (int64_t j = 0; j < kBlock && i + j < n; ++j) {
        const int64_t kj = g.key(pts + (i + j) * c);
        block_keys[j] = kj;
        if (kj >= 0) {
          const uint64_t slot = mix_key((uint64_t)kj) & mask;
          __builtin_prefetch(&tkeys[slot]);
          __builtin_prefetch(&tvals[slot]);
        }
      }
    }
    const T* p = pts + i * c;
    const int64_t k = block_keys[b];
    int64_t v = -1;
    if (k >= 0 && k == last_key) {
      v = last_voxel;
    } else if (k >= 0) {
      if ((int64_t)counts.size() < max_voxels) {
        bool existed;
        const int64_t s = probe_insert<SerialAtomics>(tkeys.data(), mask, k, &existed);
        if (!existed) {
          tvals[s] = (int32_t)counts.size();
          voxel_keys.push_back(k);
          counts.push_back(0);
          std::fill_n(vox + (int64_t)tvals[s] * P * c, P * c, (V)0);
        }
        v = tvals[s];
      } else {  // capped: only the voxels there are
        const int64_t s = probe_find(tkeys.data(), mask, k);
        v = s < 0 ? -1 : tvals[s];
      }
      last_key = k;
      last_voxel = v;
    }
    pv[i] = v;
    if (v < 0) continue;
    const int32_t slot = counts[v]++;
    if (slot < P) {
      V* dst = vox + (v * P + slot) * c;
      for (int64_t f = 0; f < c; ++f) dst[f] = (V)p[f];
    }
  }
  const int64_t m = (int64_t)counts.size();
  voxels = voxels.narrow(0, 0, m);
  if (2 * m < bound) voxels = voxels.clone();  // give the unused rows back
  vox = voxels.data_ptr<V>();
  auto coords = at::empty({m, g.dims}, points.options().dtype(at::kInt));
  auto num = at::empty({m}, points.options().dtype(at::kInt));
  int32_t* co = coords.data_ptr<int32_t>();
  int32_t* np = num.data_ptr<int32_t>();
  at::parallel_for(0, m, 1 << 12, [&](int64_t a, int64_t b) {
    for (int64_t v = a; v < b; ++v) {
      g.decode(voxel_keys[v], co + v * g.dims);
      np[v] = (int32_t)std::min<int64_t>(counts[v], P);
      if (empty_mean) fill_mean(vox + v * P * c, np[v], P, c);
    }
  });
  return {voxels, coords, num, point_voxel};
}

// The op's kernels for the points' dtype T and the voxels' V (run_voxelize picks them).
struct Impl {
  int64_t max_voxels, max_points;
  bool empty_mean;
  template <typename T, typename V>
  VoxelizeResult run(const at::Tensor& p, const VoxelGrid& g, at::ScalarType vdtype) const {
    return voxelize_impl<T, V>(p, g, max_voxels, max_points, empty_mean, vdtype);
  }
};

}  // namespace

VoxelizeResult voxelize_cpu(const at::Tensor& points, at::ArrayRef<double> voxel_size, at::ArrayRef<double> range_min,
                            at::IntArrayRef grid_size, at::IntArrayRef point_axes, int64_t max_voxels,
                            int64_t max_points, bool empty_mean, c10::optional<at::ScalarType> voxel_dtype) {
  return run_voxelize(points, voxel_size, range_min, grid_size, point_axes, max_voxels, max_points, voxel_dtype,
                      Impl{max_voxels, max_points, empty_mean});
}

}  // namespace sgn

TORCH_LIBRARY_IMPL(sgn, CPU, m) { m.impl("voxelize", &sgn::voxelize_cpu); }
