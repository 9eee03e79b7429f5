// Which vector instruction sets the CPU kernels use: what the CPU has, capped by ATen's own
// variable ATEN_CPU_CAPABILITY (default | avx2 | avx512), so that one setting picks the same
// class of kernels in ATen and in sgn (results depend on the kernels' summation and rounding:
// a run on an AVX-512 machine with ATEN_CPU_CAPABILITY=avx2, ONEDNN_MAX_CPU_ISA=AVX2 and
// MKL_ENABLE_INSTRUCTIONS=AVX2 sums as an AVX2 machine does). Read once per process.
#pragma once

#include <cstdlib>
#include <cstring>

namespace sgn {

// 0: no vector kernels (ATen's "default"), 1: up to AVX2, 2: up to AVX-512
inline int cpu_isa_cap() {
  static const int cap = [] {
    const char* v = std::getenv("ATEN_CPU_CAPABILITY");
    if (v == nullptr || *v == '\0') return 2;
    if (std::strcmp(v, "default") == 0) return 0;
    if (std::strcmp(v, "avx2") == 0) return 1;
    return 2;
  }();
  return cap;
}

inline bool cpu_avx512() {
  static const bool on = cpu_isa_cap() >= 2 && __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl");
  return on;
}

inline bool cpu_avx2() {
  static const bool on = cpu_isa_cap() >= 1 && __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  return on;
}

}  // namespace sgn
