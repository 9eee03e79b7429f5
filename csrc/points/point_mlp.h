// The SVPN's point voxeliser in one op, point_mlp_voxelize (SPEC §6.3): the points inside a
// box, their voxels on a grid (sorted, as unique_coords gives them), and per voxel the mean
// of relu(LayerNorm(Linear([p, p - voxel mean of p, p - voxel corner]))) over its points.
// CPU only (point_mlp_cpu.cpp); other devices run the op-by-op form (sgn.sparse.point_mlp).
#pragma once

#include <ATen/ATen.h>

#include "common/checks.h"

namespace sgn {

// Shapes, dtypes (float32) and devices of the op's tensors, naming the argument.
void check_point_mlp_args(const at::Tensor& points, const at::Tensor& points_batch, const at::Tensor& lower,
                          const at::Tensor& upper, at::IntArrayRef grid_size, int64_t batch_size,
                          const at::Tensor& weight, const at::Tensor& bias, const at::Tensor& norm_weight,
                          const at::Tensor& norm_bias);

}  // namespace sgn
