// SGN_HD marks code that both devices run: the CPU kernels call it from host code, the
// CUDA kernels from device code, so the two sides share one algorithm.
#pragma once

#ifdef __CUDACC__
#define SGN_HD __host__ __device__ __forceinline__
#else
#define SGN_HD inline
#endif
