// The sgn op library: the op schemas (op_schemas.h) and the build queries. Each op family
// registers its own kernels beside its code (TORCH_LIBRARY_IMPL(sgn, CPU | CUDA) in *_cpu.cpp /
// *_cuda.cu). Python autograd wrappers live in sgn/sparse/conv.py and sgn/sparse/scatter.py.
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <string>

#include "common/cpu_isa.h"
#include "op_schemas.h"

#include <Python.h>

// The one Python symbol of the library, weak: the library also loads into a process without
// Python (a C++ program that runs an AOTInductor package, examples/cpp/sgn_run.cpp), where the
// module init below never runs.
#pragma weak PyModule_Create2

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
// the vector kernels the CPU ops run: "avx512", "avx2" or "none" (common/cpu_isa.h)
std::string cpu_kernels() { return sgn::cpu_avx512() ? "avx512" : sgn::cpu_avx2() ? "avx2" : "none"; }
}  // namespace

TORCH_LIBRARY(sgn, m) {
  m.def("built_with_cuda() -> bool", &built_with_cuda);
  m.def("built_with_openmp() -> bool", &built_with_openmp);
  m.def("num_threads() -> int", &num_threads);
  m.def("cpu_kernels() -> str", &cpu_kernels);
  sgn::define_op_schemas(m);
}

// `import sgn._C` loads this library, which registers the ops above; the module itself is empty.
extern "C" PyObject* PyInit__C(void) {
  static struct PyModuleDef def = {PyModuleDef_HEAD_INIT, "_C", "sgn C++ ops (torch.ops.sgn)", -1, nullptr};
  return PyModule_Create(&def);
}
