// Block-level CUDA code: shared memory and launches with an explicit configuration.
// Kernels declare shared memory with these macros, never with a plain __shared__, so that the
// CUDA simulation (tests/cuda_sim) can check every access for races between threads, bounds and
// reads of bytes no thread wrote; on a GPU they are the plain declarations.
//   SGN_SHARED_ARRAY(T, name, n)   a static __shared__ T[n]; `name` is a smem_ptr<T> to it
//   SGN_DYNAMIC_SHARED(T, name)    the launch's dynamic shared memory as a smem_ptr<T>
//   smem_cast<U>(p)                the same shared bytes seen as U (carving the dynamic buffer)
// smem_ptr<T> is T* on the GPU; index it and do arithmetic on it as on a pointer, but read an
// element into a variable of type T before converting it (`const T v = p[i];`).
#pragma once

#include <cstdint>

namespace sgn {

#ifdef SGN_CUDA_SIM
template <typename T>
using smem_ptr = ::sgn_sim::SharedPtr<T>;
template <typename U, typename T>
smem_ptr<U> smem_cast(smem_ptr<T> p) {
  return smem_ptr<U>(p.alloc(), p.byte());
}
#define SGN_SHARED_ARRAY(T, name, n)          \
  static constexpr char sgn_key_##name = 0;   \
  const ::sgn::smem_ptr<T> name(::sgn_sim::static_shared(&sgn_key_##name, (long long)(n) * sizeof(T), #name), 0)
#define SGN_DYNAMIC_SHARED(T, name) const ::sgn::smem_ptr<T> name(::sgn_sim::dynamic_shared(#name), 0)
#else
template <typename T>
using smem_ptr = T*;
template <typename U, typename T>
__device__ __forceinline__ U* smem_cast(T* p) {
  return reinterpret_cast<U*>(p);
}
#define SGN_SHARED_ARRAY(T, name, n)                 \
  __shared__ __align__(128) T sgn_storage_##name[n]; \
  T* const name = sgn_storage_##name
#define SGN_DYNAMIC_SHARED(T, name)                                \
  extern __shared__ __align__(128) unsigned char sgn_dynamic_smem[]; \
  T* const name = reinterpret_cast<T*>(sgn_dynamic_smem)
#endif

// Bytes rounded up to 128, so that each region carved from dynamic shared memory starts aligned
// (WMMA needs 32-byte aligned tiles).
constexpr int64_t smem_round(int64_t bytes) { return (bytes + 127) / 128 * 128; }

}  // namespace sgn

// kernel<<<grid, block, shared_bytes>>>(args...) on the current stream, checked.
#define SGN_LAUNCH_CONFIG(kernel, grid, block, shared_bytes, ...)                                   \
  do {                                                                                             \
    SGN_KERNEL_CALL(kernel, grid, block, shared_bytes, at::cuda::getCurrentCUDAStream(), __VA_ARGS__); \
    C10_CUDA_KERNEL_LAUNCH_CHECK();                                                                \
  } while (0)
