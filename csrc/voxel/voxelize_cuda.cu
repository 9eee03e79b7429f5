// Hard voxelisation on the GPU, with the CPU's result (voxels numbered by their first point, each
// voxel's points in input order), deterministic: a hash table keeps each voxel's smallest point
// index (atomicMin), the first points' ranks (a cumulative sum) number the voxels, and a stable
// sort of the points by voxel gives each point its place. One sync, for the voxel count.
#include <torch/library.h>

#include "common/cuda_launch.cuh"
#include "hash/hash_table_cuda.cuh"
#include "voxel/voxelize.h"

namespace sgn {

namespace {

template <typename T>
__global__ void keys_kernel(const T* pts, int64_t c, VoxelGrid g, int64_t* keys, int64_t n) {
  SGN_CUDA_LOOP(i, n) keys[i] = g.key(pts + i * c);
}

// Each key's slot, holding the smallest point index with that key.
__global__ void insert_first_kernel(int64_t* tk, int32_t* first, uint64_t mask, const int64_t* keys, int64_t* slots,
                                    int64_t n) {
  SGN_CUDA_LOOP(i, n) {
    int64_t s = -1;
    if (keys[i] >= 0) {
      bool existed;
      s = probe_insert<CudaAtomics>(tk, mask, keys[i], &existed);
      atomicMin(&first[s], (int)i);  // integer minimum: the same in any order
    }
    slots[i] = s;
  }
}

__global__ void first_flag_kernel(const int64_t* slots, const int32_t* first, int64_t* is_first, int64_t n) {
  SGN_CUDA_LOOP(i, n) is_first[i] = slots[i] >= 0 && first[slots[i]] == (int32_t)i;
}

// rank: inclusive cumulative sum of is_first (a voxel's number is its first point's rank - 1).
__global__ void voxel_of_point_kernel(const int64_t* slots, const int32_t* first, const int64_t* rank,
                                      const int64_t* keys, int64_t max_voxels, int64_t* point_voxel,
                                      int64_t* voxel_keys, int32_t* counts, int64_t n) {
  SGN_CUDA_LOOP(i, n) {
    int64_t v = -1;
    if (slots[i] >= 0) {
      const int32_t f = first[slots[i]];
      v = rank[f] - 1;
      if (v >= max_voxels) v = -1;
    }
    point_voxel[i] = v;
    if (v >= 0) {
      atomicAdd(&counts[v], 1);  // integer counts: exact in any order
      if (first[slots[i]] == (int32_t)i) voxel_keys[v] = keys[i];
    }
  }
}

// order: the points sorted stably by voxel (the points of no voxel first); start: each voxel's
// first position in that order.
__global__ void place_kernel(const int64_t* order, const int64_t* point_voxel, const int64_t* start, int32_t* place,
                             int64_t n) {
  SGN_CUDA_LOOP(p, n) {
    const int64_t i = order[p];
    const int64_t v = point_voxel[i];
    place[i] = v < 0 ? -1 : (int32_t)(p - start[v]);
  }
}

template <typename T, typename V>
__global__ void copy_points_kernel(const T* pts, int64_t c, const int64_t* point_voxel, const int32_t* place,
                                   int64_t P, V* vox, int64_t n) {
  SGN_CUDA_LOOP(i, n) {
    const int64_t v = point_voxel[i];
    if (v < 0 || place[i] >= P) continue;
    V* dst = vox + (v * P + place[i]) * c;
    for (int64_t k = 0; k < c; ++k) dst[k] = (V)pts[i * c + k];
  }
}

template <typename V>
__global__ void finish_voxels_kernel(VoxelGrid g, const int64_t* voxel_keys, const int32_t* counts, int64_t P,
                                     int64_t c, bool empty_mean, V* vox, int32_t* coords, int32_t* num, int64_t m) {
  SGN_CUDA_LOOP(v, m) {
    g.decode(voxel_keys[v], coords + v * g.dims);
    num[v] = counts[v] < P ? counts[v] : (int32_t)P;
    if (empty_mean) fill_mean(vox + v * P * c, num[v], P, c);
  }
}

template <typename T, typename V>
VoxelizeResult voxelize_impl(const at::Tensor& points, const VoxelGrid& g, int64_t max_voxels, int64_t P,
                             bool empty_mean, at::ScalarType vdtype) {
  const int64_t n = points.size(0), c = points.size(1);
  auto long_opts = points.options().dtype(at::kLong);
  auto int_opts = points.options().dtype(at::kInt);
  auto keys = at::empty({n}, long_opts);
  SGN_LAUNCH(keys_kernel<T>, n, points.data_ptr<T>(), c, g, keys.data_ptr<int64_t>(), n);
  CudaTable t = cuda_table(n, 0, points.device());
  auto first = at::full_like(t.vals, INT32_MAX);
  auto slots = at::empty({n}, long_opts);
  SGN_LAUNCH(insert_first_kernel, n, t.keys.data_ptr<int64_t>(), first.data_ptr<int32_t>(), t.mask(),
             keys.data_ptr<int64_t>(), slots.data_ptr<int64_t>(), n);
  auto is_first = at::empty({n}, long_opts);
  SGN_LAUNCH(first_flag_kernel, n, slots.data_ptr<int64_t>(), first.data_ptr<int32_t>(),
             is_first.data_ptr<int64_t>(), n);
  auto rank = is_first.cumsum(0);
  const int64_t all = n == 0 ? 0 : rank[n - 1].item<int64_t>();  // the one sync
  const int64_t m = std::min(all, max_voxels);
  auto point_voxel = at::empty({n}, long_opts);
  auto voxel_keys = at::empty({m}, long_opts);
  auto counts = at::zeros({m}, int_opts);
  SGN_LAUNCH(voxel_of_point_kernel, n, slots.data_ptr<int64_t>(), first.data_ptr<int32_t>(),
             rank.data_ptr<int64_t>(), keys.data_ptr<int64_t>(), max_voxels, point_voxel.data_ptr<int64_t>(),
             voxel_keys.data_ptr<int64_t>(), counts.data_ptr<int32_t>(), n);
  auto order = std::get<1>(point_voxel.sort(/*stable=*/true, 0, false));
  auto counts64 = counts.to(at::kLong);
  auto start = counts64.cumsum(0) - counts64 + (point_voxel < 0).sum();  // after the points of no voxel
  auto place = at::empty({n}, int_opts);
  SGN_LAUNCH(place_kernel, n, order.data_ptr<int64_t>(), point_voxel.data_ptr<int64_t>(), start.data_ptr<int64_t>(),
             place.data_ptr<int32_t>(), n);
  auto voxels = at::zeros({m, P, c}, points.options().dtype(vdtype));
  auto coords = at::empty({m, g.dims}, int_opts);
  auto num = at::empty({m}, int_opts);
  SGN_LAUNCH((copy_points_kernel<T, V>), n, points.data_ptr<T>(), c, point_voxel.data_ptr<int64_t>(),
             place.data_ptr<int32_t>(), P, voxels.data_ptr<V>(), n);
  SGN_LAUNCH(finish_voxels_kernel<V>, m, g, voxel_keys.data_ptr<int64_t>(), counts.data_ptr<int32_t>(), P, c,
             empty_mean, voxels.data_ptr<V>(), coords.data_ptr<int32_t>(), num.data_ptr<int32_t>(), m);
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

VoxelizeResult voxelize_cuda(const at::Tensor& points, at::ArrayRef<double> voxel_size, at::ArrayRef<double> range_min,
                             at::IntArrayRef grid_size, at::IntArrayRef point_axes, int64_t max_voxels,
                             int64_t max_points, bool empty_mean, c10::optional<at::ScalarType> voxel_dtype) {
  const c10::cuda::CUDAGuard guard(points.device());
  return run_voxelize(points, voxel_size, range_min, grid_size, point_axes, max_voxels, max_points, voxel_dtype,
                      Impl{max_voxels, max_points, empty_mean});
}

}  // namespace sgn

TORCH_LIBRARY_IMPL(sgn, CUDA, m) { m.impl("voxelize", &sgn::voxelize_cuda); }
