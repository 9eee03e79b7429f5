// The op schemas of the sgn extension, in one place. Each op family registers its own
// kernels beside its code (TORCH_LIBRARY_IMPL(sgn, CPU | CUDA) in *_cpu.cpp / *_cuda.cu).
// Python autograd wrappers live in sgn/sparse/functional.py.
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <Python.h>

namespace {
bool built_with_cuda() {
#ifdef SGN_WITH_CUDA
  return true;
#else
  return false;
#endif
}
bool built_with_openmp() {
#ifdef _OPENMP
  return true;
#else
  return false;
#endif
}
int64_t num_threads() { return at::get_num_threads(); }
}  // namespace

TORCH_LIBRARY(sgn, m) {
  m.def("built_with_cuda() -> bool", &built_with_cuda);
  m.def("built_with_openmp() -> bool", &built_with_openmp);
  m.def("num_threads() -> int", &num_threads);
  m.def("hash_build(Tensor keys, int capacity) -> (Tensor, Tensor)");
  m.def("hash_query(Tensor table_keys, Tensor table_vals, Tensor queries) -> Tensor");
  m.def("unique_coords(Tensor coords) -> (Tensor, Tensor, Tensor)");
  m.def("subm_map(Tensor coords, int[] spatial_shape, int batch_size, int[] kernel_size, int[] dilation) -> Tensor");
  m.def("conv_map(Tensor coords, int[] spatial_shape, int batch_size, int[] kernel_size, int[] stride, "
        "int[] padding, int[] dilation, int[] out_shape) -> (Tensor, Tensor)");
  m.def("invert_map(Tensor nbr, int n_in) -> Tensor");
  m.def("conv_forward(Tensor x, Tensor weight, Tensor? bias, Tensor nbr, int centre, int algo=0, bool reverse=False) -> Tensor");
  m.def("conv_weight_grad(Tensor x, Tensor grad_out, Tensor nbr, int centre, int algo=0) -> Tensor");
  m.def("scatter_sum(Tensor src, Tensor index, int dim_size) -> Tensor");
  m.def("scatter_count(Tensor index, int dim_size) -> Tensor");
  m.def("scatter_max(Tensor src, Tensor index, int dim_size) -> (Tensor, Tensor)");
  m.def("upsample_head(Tensor x, Tensor norm_weight, Tensor norm_bias, Tensor weight, Tensor bias, float eps) -> Tensor");
}

// `import sgn._C` loads this library, which registers the ops above; the module itself is empty.
extern "C" PyObject* PyInit__C(void) {
  static struct PyModuleDef def = {PyModuleDef_HEAD_INIT, "_C", "sgn C++ ops (torch.ops.sgn)", -1, nullptr};
  return PyModule_Create(&def);
}
