// SGN_HD marks code that both devices run: the CPU kernels call it from host code, the
// CUDA kernels from device code, so the two sides share one algorithm.
#pragma once

#ifdef __CUDACC__
#define SGN_HD __host__ __device__ __forceinline__
#else
#define SGN_HD inline
#endif

// SGN_HD_FORCE: SGN_HD that the host compiler must inline too, so a helper called from a
// kernel compiled for one ISA (__attribute__((target))) is compiled for that ISA.
#ifdef __CUDACC__
#define SGN_HD_FORCE __host__ __device__ __forceinline__
#else
#define SGN_HD_FORCE inline __attribute__((always_inline))
#endif
