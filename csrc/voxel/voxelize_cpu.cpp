// Hard voxelisation on the CPU. The voxel numbering (by first point) is a sequential pass over the
// points' keys through a hash table; the keys before it and the copies and means after it run in
// parallel, each element written by one thread, so the result is the same for any thread count.
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <vector>

#include "common/hash_probe.h"
#include "voxel/voxelize.h"

namespace sgn {

namespace {

// The probing of hash_probe.h without atomics: the numbering pass is one thread.
struct SerialAtomics {
  static inline int64_t load(int64_t* p) { return *p; }
  static inline int64_t cas(int64_t* p, int64_t expected, int64_t desired) {
    const int64_t cur = *p;
    if (cur == expected) *p = desired;
    return cur;
  }
};

constexpr int32_t kCapped = -2;  // a voxel past max_voxels: its points are dropped

template <typename T, typename V>
VoxelizeResult voxelize_impl(const at::Tensor& points, const VoxelGrid& g, int64_t max_voxels, int64_t P,
                             bool empty_mean, at::ScalarType vdtype) {
  const int64_t n = points.size(0), c = points.size(1);
  const T* pts = points.data_ptr<T>();
  std::vector<int64_t> keys(n);
  at::parallel_for(0, n, 1 << 14, [&](int64_t a, int64_t b) {
    for (int64_t i = a; i < b; ++i) keys[i] = g.key(pts + i * c);
  });
  // voxel of each point (-1: none) and its place in the voxel, in input order
  auto point_voxel = at::empty({n}, points.options().dtype(at::kLong));
  int64_t* pv = point_voxel.data_ptr<int64_t>();
  std::vector<int32_t> place(n);
  std::vector<int64_t> voxel_keys;
  std::vector<int32_t> counts;
  const int64_t cap = table_capacity(n);
  std::vector<int64_t> tkeys(cap, kEmptyKey);
  std::vector<int32_t> tvals(cap);
  const uint64_t mask = (uint64_t)(cap - 1);
  for (int64_t i = 0; i < n; ++i) {
    const int64_t k = keys[i];
    if (k < 0) {
      pv[i] = -1;
      continue;
    }
    bool existed;
    const int64_t s = probe_insert<SerialAtomics>(tkeys.data(), mask, k, &existed);
    if (!existed) {
      if ((int64_t)counts.size() < max_voxels) {
        tvals[s] = (int32_t)counts.size();
        voxel_keys.push_back(k);
        counts.push_back(0);
      } else {
        tvals[s] = kCapped;
      }
    }
    const int32_t v = tvals[s];
    if (v == kCapped) {
      pv[i] = -1;
      continue;
    }
    pv[i] = v;
    place[i] = counts[v]++;
  }
  const int64_t m = (int64_t)counts.size();
  auto voxels = at::zeros({m, P, c}, points.options().dtype(vdtype));
  auto coords = at::empty({m, g.dims}, points.options().dtype(at::kInt));
  auto num = at::empty({m}, points.options().dtype(at::kInt));
  V* vox = voxels.data_ptr<V>();
  at::parallel_for(0, n, 1 << 13, [&](int64_t a, int64_t b) {
    for (int64_t i = a; i < b; ++i) {
      if (pv[i] < 0 || place[i] >= P) continue;
      V* dst = vox + (pv[i] * P + place[i]) * c;
      for (int64_t k = 0; k < c; ++k) dst[k] = (V)pts[i * c + k];
    }
  });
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

}  // namespace

VoxelizeResult voxelize_cpu(const at::Tensor& points, at::ArrayRef<double> voxel_size, at::ArrayRef<double> range_min,
                            at::IntArrayRef grid_size, at::IntArrayRef point_axes, int64_t max_voxels,
                            int64_t max_points, bool empty_mean, c10::optional<at::ScalarType> voxel_dtype) {
  const VoxelGrid g = check_voxelize_args(points, voxel_size, range_min, grid_size, point_axes, max_voxels,
                                          max_points, voxel_dtype);
  const auto p = points.contiguous();
  const auto vdtype = voxel_dtype.value_or(p.scalar_type());
  VoxelizeResult out;
  AT_DISPATCH_FLOATING_TYPES(p.scalar_type(), "voxelize", [&] {
    using T = scalar_t;
    if (vdtype == at::kFloat)
      out = voxelize_impl<T, float>(p, g, max_voxels, max_points, empty_mean, vdtype);
    else
      out = voxelize_impl<T, double>(p, g, max_voxels, max_points, empty_mean, vdtype);
  });
  return out;
}

}  // namespace sgn

TORCH_LIBRARY_IMPL(sgn, CPU, m) { m.impl("voxelize", &sgn::voxelize_cpu); }
