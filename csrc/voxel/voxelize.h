// Hard voxelisation of a point cloud (spconv's point-to-voxel semantics): points [N, C] into at
// most max_voxels voxels of at most max_points points each, voxels numbered by their first point,
// each voxel's points in input order. CPU in voxelize_cpu.cpp, CUDA in voxelize_cuda.cu; the
// per-point and per-voxel arithmetic below is the one both run.
#pragma once

#include <cstdint>

#include "common/checks.h"
#include "common/hd.h"

namespace sgn {

constexpr int kMaxVoxelDims = 4;

// The voxel grid: output axis j reads point column axis[j]; its voxel size and lower bound are
// float32 (spconv keeps them in float32, and the arithmetic below must round as its does).
struct VoxelGrid {
  int dims;
  int axis[kMaxVoxelDims];
  float size[kMaxVoxelDims];
  float lo[kMaxVoxelDims];
  int64_t shape[kMaxVoxelDims];
  int64_t stride[kMaxVoxelDims];  // row-major over the output axes

  // The voxel key of point p (its C features), or -1 when outside the grid (NaN included):
  // floor((p - lo) / size) per axis, in the points' precision T. (floor(q) is in [0, shape) exactly
  // when q is, and is then q truncated: no floor call.)
  template <typename T>
  SGN_HD int64_t key(const T* p) const {
    int64_t k = 0;
    for (int j = 0; j < dims; ++j) {
      const T q = (p[axis[j]] - (T)lo[j]) / (T)size[j];
      if (!(q >= (T)0 && q < (T)shape[j])) return -1;
      k += (int64_t)q * stride[j];
    }
    return k;
  }

  SGN_HD void decode(int64_t k, int32_t* coord) const {
    for (int j = 0; j < dims; ++j) coord[j] = (int32_t)((k / stride[j]) % shape[j]);
  }
};

// A voxel of n stored points (n <= P) of C features: slots n .. P - 1 get each feature's mean over
// the n points, summed in slot order in the voxels' precision V (spconv's GPU rule).
template <typename V>
SGN_HD void fill_mean(V* voxel, int64_t n, int64_t P, int64_t C) {
  if (n <= 0) return;
  for (int64_t k = 0; k < C; ++k) {
    V sum = 0;
    for (int64_t j = 0; j < n; ++j) sum += voxel[j * C + k];
    const V mean = sum / (V)n;
    for (int64_t j = n; j < P; ++j) voxel[j * C + k] = mean;
  }
}

// The op's arguments, checked (naming each) and turned into a grid.
VoxelGrid check_voxelize_args(const at::Tensor& points, at::ArrayRef<double> voxel_size,
                              at::ArrayRef<double> range_min, at::IntArrayRef grid_size, at::IntArrayRef point_axes,
                              int64_t max_voxels, int64_t max_points, c10::optional<at::ScalarType> voxel_dtype);

// (voxels [M, P, C], coords [M, D] int32, num_points [M] int32, point_voxel [N] int64)
using VoxelizeResult = std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor>;

// A device's voxelize op: the arguments checked, the points made contiguous, and
// impl.template operator()<T, V>(points, grid, vdtype) run for the points' dtype T and the voxels'
// V (float or double). Both devices' entry points are this.
template <typename Impl>
VoxelizeResult run_voxelize(const at::Tensor& points, at::ArrayRef<double> voxel_size, at::ArrayRef<double> range_min,
                            at::IntArrayRef grid_size, at::IntArrayRef point_axes, int64_t max_voxels,
                            int64_t max_points, c10::optional<at::ScalarType> voxel_dtype, const Impl& impl) {
  const VoxelGrid g = check_voxelize_args(points, voxel_size, range_min, grid_size, point_axes, max_voxels,
                                          max_points, voxel_dtype);
  const auto p = points.contiguous();
  const auto vdtype = voxel_dtype.value_or(p.scalar_type());
  const bool pd = p.scalar_type() == at::kDouble, vd = vdtype == at::kDouble;
  if (pd) return vd ? impl.template run<double, double>(p, g, vdtype) : impl.template run<double, float>(p, g, vdtype);
  return vd ? impl.template run<float, double>(p, g, vdtype) : impl.template run<float, float>(p, g, vdtype);
}

VoxelizeResult voxelize_cpu(const at::Tensor& points, at::ArrayRef<double> voxel_size, at::ArrayRef<double> range_min,
                            at::IntArrayRef grid_size, at::IntArrayRef point_axes, int64_t max_voxels,
                            int64_t max_points, bool empty_mean, c10::optional<at::ScalarType> voxel_dtype);

}  // namespace sgn
