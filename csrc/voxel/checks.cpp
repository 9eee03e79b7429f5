// The voxelize op's argument checks, device-neutral, naming the argument.
#include <cmath>
#include <limits>

#include "voxel/voxelize.h"

namespace sgn {

VoxelGrid check_voxelize_args(const at::Tensor& points, at::ArrayRef<double> voxel_size,
                              at::ArrayRef<double> range_min, at::IntArrayRef grid_size, at::IntArrayRef point_axes,
                              int64_t max_voxels, int64_t max_points, c10::optional<at::ScalarType> voxel_dtype) {
  SGN_CHECK_DIM(points, 2, "points");
  TORCH_CHECK(points.scalar_type() == at::kFloat || points.scalar_type() == at::kDouble,
              "sgn: voxelize: points must be float32 or float64, got ", points.scalar_type(),
              " (convert with points.float())");
  TORCH_CHECK(points.size(0) < INT32_MAX, "sgn: voxelize: at most 2^31 - 1 points, got ", points.size(0));
  const int64_t d = (int64_t)point_axes.size();
  TORCH_CHECK(d >= 1 && d <= kMaxVoxelDims, "sgn: voxelize: 1 to ", kMaxVoxelDims, " axes, got ", d);
  TORCH_CHECK((int64_t)voxel_size.size() == d && (int64_t)range_min.size() == d && (int64_t)grid_size.size() == d,
              "sgn: voxelize: voxel_size, range_min and grid_size need one entry per axis (", d, "), got ",
              voxel_size.size(), ", ", range_min.size(), " and ", grid_size.size());
  TORCH_CHECK(max_voxels >= 0, "sgn: voxelize: max_voxels must be >= 0, got ", max_voxels);
  TORCH_CHECK(max_points >= 0, "sgn: voxelize: max_points must be >= 0, got ", max_points);
  const auto vd = voxel_dtype.value_or(points.scalar_type());
  TORCH_CHECK(vd == at::kFloat || vd == at::kDouble, "sgn: voxelize: voxel_dtype must be float32 or float64, got ",
              vd);
  VoxelGrid g{};
  g.dims = (int)d;
  int64_t cells = 1;
  for (int64_t j = 0; j < d; ++j) {
    TORCH_CHECK(point_axes[j] >= 0 && point_axes[j] < points.size(1), "sgn: voxelize: point_axes[", j, "] = ",
                point_axes[j], " is not a column of points [N, ", points.size(1), "]");
    const float size = (float)voxel_size[j];
    TORCH_CHECK(std::isfinite(size) && size > 0, "sgn: voxelize: voxel_size[", j, "] must be > 0, got ",
                voxel_size[j]);
    TORCH_CHECK(std::isfinite((float)range_min[j]), "sgn: voxelize: range_min[", j, "] must be finite, got ",
                range_min[j]);
    TORCH_CHECK(grid_size[j] > 0, "sgn: voxelize: grid_size[", j, "] must be > 0, got ", grid_size[j]);
    TORCH_CHECK(cells <= std::numeric_limits<int64_t>::max() / 4 / grid_size[j],
                "sgn: voxelize: the grid ", grid_size, " has too many cells for int64 keys");
    cells *= grid_size[j];
    g.axis[j] = (int)point_axes[j];
    g.size[j] = size;
    g.lo[j] = (float)range_min[j];
    g.shape[j] = grid_size[j];
  }
  int64_t prod = 1;
  for (int64_t j = d - 1; j >= 0; --j) {
    g.stride[j] = prod;
    prod *= g.shape[j];
  }
  return g;
}

}  // namespace sgn
