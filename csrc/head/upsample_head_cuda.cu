// The fused output head on CUDA: one thread per output voxel. It interpolates its C channels
// from the eight source voxels, takes the LayerNorm statistics over them (two passes, as the
// CPU does) and accumulates the Linear's K outputs in registers, kOut at a time.
#include <torch/library.h>

#include "common/cuda_launch.cuh"
#include "head/upsample_head.h"

namespace sgn {

namespace {

constexpr int kOut = 16;  // Linear outputs accumulated per pass over the channels

template <typename T>
__global__ void upsample_head_kernel(const T* __restrict__ x, const T* __restrict__ gamma,
                                     const T* __restrict__ beta, const T* __restrict__ w,
                                     const T* __restrict__ bias, T* __restrict__ out, int64_t X, int64_t Y,
                                     int64_t Z, int64_t C, int64_t K, T eps, int64_t n) {
  SGN_CUDA_LOOP(i, n) {
    const int64_t OX = 2 * X, OY = 2 * Y, OZ = 2 * Z;
    const int64_t oz = i % OZ, oy = i / OZ % OY, ox = i / (OZ * OY) % OX, b = i / (OZ * OY * OX);
    const auto tx = head::taps<T>(ox, X, OX);
    const auto ty = head::taps<T>(oy, Y, OY);
    const auto tz = head::taps<T>(oz, Z, OZ);
    const int64_t ix[2] = {tx.i0, tx.i1}, iy[2] = {ty.i0, ty.i1}, iz[2] = {tz.i0, tz.i1};
    const T lx[2] = {tx.l0, tx.l1}, ly[2] = {ty.l0, ty.l1}, lz[2] = {tz.l0, tz.l1};
    const T* p[8];
    T lw[8];
    for (int q = 0; q < 8; ++q) {
      const int a = q >> 2, e = (q >> 1) & 1, f = q & 1;
      p[q] = x + (((b * X + ix[a]) * Y + iy[e]) * Z + iz[f]) * C;
      lw[q] = lx[a] * ly[e] * lz[f];
    }
    auto value = [&](int64_t c) {
      T s = T(0);
      for (int q = 0; q < 8; ++q) s += lw[q] * p[q][c];
      return s;
    };
    T mean = T(0);
    for (int64_t c = 0; c < C; ++c) mean += value(c);
    mean /= T(C);
    T var = T(0);
    for (int64_t c = 0; c < C; ++c) {
      const T d = value(c) - mean;
      var += d * d;
    }
    const T rstd = T(1) / sqrt(var / T(C) + eps);
    T* o = out + i * K;
    for (int64_t k0 = 0; k0 < K; k0 += kOut) {
      const int nk = K - k0 < kOut ? (int)(K - k0) : kOut;
      T acc[kOut];
      for (int k = 0; k < kOut; ++k) acc[k] = k < nk ? bias[k0 + k] : T(0);
      for (int64_t c = 0; c < C; ++c) {
        const T xh = (value(c) - mean) * rstd * gamma[c] + beta[c];
        for (int k = 0; k < kOut; ++k)
          if (k < nk) acc[k] += w[(k0 + k) * C + c] * xh;
      }
      for (int k = 0; k < nk; ++k) o[k0 + k] = acc[k];
    }
  }
}

}  // namespace

at::Tensor upsample_head_cuda(const at::Tensor& x, const at::Tensor& norm_weight, const at::Tensor& norm_bias,
                              const at::Tensor& weight, const at::Tensor& bias, double eps) {
  check_upsample_head_args(x, norm_weight, norm_bias, weight, bias);
  const c10::cuda::CUDAGuard guard(x.device());
  const int64_t B = x.size(0), X = x.size(1), Y = x.size(2), Z = x.size(3), C = x.size(4), K = weight.size(0);
  at::Tensor out = at::empty({B, 2 * X, 2 * Y, 2 * Z, K}, x.options());
  if (out.numel() == 0) return out;
  TORCH_CHECK(C > 0, "sgn: upsample_head needs at least one feature channel");
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "upsample_head_cuda", [&] {
    SGN_LAUNCH(upsample_head_kernel<scalar_t>, out.numel() / K, x.data_ptr<scalar_t>(),
               norm_weight.data_ptr<scalar_t>(), norm_bias.data_ptr<scalar_t>(), weight.data_ptr<scalar_t>(),
               bias.data_ptr<scalar_t>(), out.data_ptr<scalar_t>(), X, Y, Z, C, K, (scalar_t)eps, out.numel() / K);
  });
  return out;
}

}  // namespace sgn

TORCH_LIBRARY_IMPL(sgn, CUDA, m) { m.impl("upsample_head", &sgn::upsample_head_cuda); }
