// The point voxeliser's argument checks, naming the argument.
#include "points/point_mlp.h"

namespace sgn {

void check_point_mlp_args(const at::Tensor& points, const at::Tensor& points_batch, const at::Tensor& lower,
                          const at::Tensor& upper, at::IntArrayRef grid_size, int64_t batch_size,
                          const at::Tensor& weight, const at::Tensor& bias, const at::Tensor& norm_weight,
                          const at::Tensor& norm_bias) {
  SGN_CHECK_DIM(points, 2, "points");
  TORCH_CHECK(points.size(1) == 3, "sgn: points must be [P, 3], got ", points.sizes());
  SGN_CHECK_DTYPE(points, at::kFloat, "points");
  SGN_CHECK_CONTIG(points, "points");
  SGN_CHECK_DIM(points_batch, 1, "points_batch");
  SGN_CHECK_DTYPE(points_batch, at::kLong, "points_batch");
  SGN_CHECK_CONTIG(points_batch, "points_batch");
  TORCH_CHECK(points_batch.size(0) == points.size(0), "sgn: points_batch has ", points_batch.size(0),
              " entries for ", points.size(0), " points");
  TORCH_CHECK(grid_size.size() == 3 && grid_size[0] > 0 && grid_size[1] > 0 && grid_size[2] > 0,
              "sgn: grid_size must be 3 positive sizes, got ", grid_size);
  TORCH_CHECK(batch_size > 0, "sgn: batch_size must be positive, got ", batch_size);
  for (const auto& [t, name] : {std::pair<const at::Tensor*, const char*>{&lower, "lower"}, {&upper, "upper"}}) {
    TORCH_CHECK(t->dim() == 1 && t->size(0) == 3, "sgn: ", name, " must be [3], got ", t->sizes());
    SGN_CHECK_DTYPE(*t, at::kFloat, name);
    SGN_CHECK_CONTIG(*t, name);
    SGN_CHECK_SAME_DEVICE(points, *t, "points", name);
  }
  SGN_CHECK_DIM(weight, 2, "weight (the Linear's [C, 9])");
  TORCH_CHECK(weight.size(1) == 9, "sgn: weight must be [C, 9] (x, y, z, three offsets to the voxel mean, "
              "three to the voxel corner), got ", weight.sizes());
  const int64_t C = weight.size(0);
  TORCH_CHECK(C > 0 && C <= 1024, "sgn: point_mlp_voxelize takes 1 to 1024 channels, got ", C);
  const std::pair<const at::Tensor*, const char*> params[] = {
      {&weight, "weight"}, {&bias, "bias"}, {&norm_weight, "norm_weight"}, {&norm_bias, "norm_bias"}};
  for (const auto& [t, name] : params) {
    SGN_CHECK_DTYPE(*t, at::kFloat, name);
    SGN_CHECK_CONTIG(*t, name);
    SGN_CHECK_SAME_DEVICE(points, *t, "points", name);
    if (t != &weight)
      TORCH_CHECK(t->dim() == 1 && t->size(0) == C, "sgn: ", name, " must be [", C, "], got ", t->sizes());
  }
}

}  // namespace sgn
