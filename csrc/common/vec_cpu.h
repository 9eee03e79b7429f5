// CPU vectors of W floats as GCC vector extensions (8: AVX2, 16: AVX-512), for the kernels
// that are compiled per ISA (__attribute__((target))) and picked at run time.
#pragma once

namespace sgn {

template <int W>
struct VecOf;
template <>
struct VecOf<8> {
  typedef float type __attribute__((vector_size(32)));
  typedef float unaligned __attribute__((vector_size(32), aligned(4), may_alias));
};
template <>
struct VecOf<16> {
  typedef float type __attribute__((vector_size(64)));
  typedef float unaligned __attribute__((vector_size(64), aligned(4), may_alias));
};

// Unaligned vector loads and stores (a plain vmovups: no copy through the stack).
template <int W>
inline __attribute__((always_inline)) typename VecOf<W>::type loadv(const float* p) {
  return *reinterpret_cast<const typename VecOf<W>::unaligned*>(p);
}
template <int W>
inline __attribute__((always_inline)) void storev(float* p, typename VecOf<W>::type v) {
  *reinterpret_cast<typename VecOf<W>::unaligned*>(p) = v;
}

}  // namespace sgn
