// The schemas of the sgn ops, in one place: ops.cpp defines them under torch.ops.sgn, the CUDA
// simulation (tests/cuda_sim) under its own namespaces, so both libraries have the same ops.
// Sizes that come from data (unique rows, input rows) are SymInt, so that torch.export and
// torch.compile can pass a traced size; the kernels receive it as an int64.
#pragma once

#include <torch/library.h>

namespace sgn {

inline void define_op_schemas(torch::Library& m) {
  m.def("hash_build(Tensor keys, int capacity) -> (Tensor, Tensor)");
  m.def("hash_query(Tensor table_keys, Tensor table_vals, Tensor queries) -> Tensor");
  m.def("unique_coords(Tensor coords) -> (Tensor, Tensor, Tensor)");
  m.def("subm_map(Tensor coords, int[] spatial_shape, int batch_size, int[] kernel_size, int[] dilation) -> Tensor");
  m.def("conv_map(Tensor coords, int[] spatial_shape, int batch_size, int[] kernel_size, int[] stride, "
        "int[] padding, int[] dilation, int[] out_shape, bool transposed=False) -> (Tensor, Tensor)");
  m.def("invert_map(Tensor nbr, SymInt n_in) -> Tensor");
  m.def("conv_forward(Tensor x, Tensor weight, Tensor? bias, Tensor nbr, int centre, int algo=0, bool reverse=False, "
        "bool check_map=True) -> Tensor");
  m.def("conv_weight_grad(Tensor x, Tensor grad_out, Tensor nbr, int centre, int algo=0, bool check_map=True) -> Tensor");
  m.def("pool_forward(Tensor x, Tensor nbr, int mode, bool check_map=True) -> (Tensor, Tensor)");
  m.def("pool_max_backward(Tensor grad, Tensor arg, Tensor nbr_t, bool check_map=True) -> Tensor");
  m.def("scatter_sum(Tensor src, Tensor index, SymInt dim_size) -> Tensor");
  m.def("scatter_count(Tensor index, SymInt dim_size) -> Tensor");
  m.def("scatter_max(Tensor src, Tensor index, SymInt dim_size) -> (Tensor, Tensor)");
  m.def("voxelize(Tensor points, float[] voxel_size, float[] range_min, int[] grid_size, int[] point_axes, "
        "int max_voxels, int max_points, bool empty_mean=False, ScalarType? voxel_dtype=None) -> "
        "(Tensor, Tensor, Tensor, Tensor)");
  m.def("upsample_head(Tensor x, Tensor norm_weight, Tensor norm_bias, Tensor weight, Tensor bias, float eps) -> Tensor");
  // CPU only (other devices run the torch reference): sgn.sparse.batch_norm, sgn.sparse.point_mlp
  m.def("batch_norm_relu(Tensor x, Tensor? weight, Tensor? bias, Tensor(a!)? running_mean, Tensor(b!)? running_var, "
        "bool training, float momentum, float eps, bool relu) -> (Tensor, Tensor, Tensor)");
  m.def("batch_norm_relu_backward(Tensor grad, Tensor x, Tensor y, Tensor? weight, Tensor mean, Tensor invstd, "
        "bool training, bool relu, bool need_input, bool need_params) -> (Tensor, Tensor, Tensor)");
  m.def("point_mlp_voxelize(Tensor points, Tensor points_batch, Tensor lower, Tensor upper, int[] grid_size, "
        "int batch_size, float voxel_size, float box_eps, Tensor weight, Tensor bias, Tensor norm_weight, "
        "Tensor norm_bias, float eps) -> (Tensor, Tensor)");
}

}  // namespace sgn
