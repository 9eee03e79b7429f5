// The 1:1 output head in one pass (SPEC §8.3) on the CPU: out[b, 2X, 2Y, 2Z, K] =
// Linear(LayerNorm(trilinear_x2(x)))[b, ...] for x[b, X, Y, Z, C] (channels last), with no
// full-grid temporary. Output voxels go in tiles of whole z-lines of one output x-plane: the
// tile's upsampled rows are built in a buffer that stays in cache (each output y-row once
// from its four input rows, then each voxel from two of its entries), normalised in place
// and multiplied by the Linear's weight in one GEMM. Every output voxel is computed by one
// tile, so the result is the same for any thread count.
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <vector>

#include "common/checks.h"
#include "common/cpu_isa.h"
#include "common/vec_cpu.h"
#include "head/upsample_head.h"

namespace sgn {

namespace {

constexpr int64_t kTileVoxels = 1024;  // output voxels per tile (whole z-lines)

template <typename T>
struct Head {
  const T* x;
  const T* gamma;
  const T* beta;
  int64_t X, Y, Z, C;
  T eps;
};

// The four input z-lines (rows of Z * C) an output y-row of plane (b, ox) blends:
// (x tap, y tap) = (0, 0), (0, 1), (1, 0), (1, 1).
template <typename T>
inline __attribute__((always_inline)) std::array<const T*, 4> source_rows(const Head<T>& h, int64_t b,
                                                                          const head::Taps<T>& tx,
                                                                          const head::Taps<T>& ty) {
  const int64_t ZC = h.Z * h.C;
  const auto at = [&](int64_t ix, int64_t iy) { return h.x + ((b * h.X + ix) * h.Y + iy) * ZC; };
  return {at(tx.i0, ty.i0), at(tx.i0, ty.i1), at(tx.i1, ty.i0), at(tx.i1, ty.i1)};
}

// LayerNorm of one row v[0..C) in place: (v - mean) / sqrt(var + eps) * gamma + beta with the
// biased variance (torch's), two passes over the row, each summed in kLanes interleaved
// partial sums.
constexpr int kLanes = 8;

template <typename T>
inline __attribute__((always_inline)) T lane_sum(const T* v, int64_t C, T shift, bool square) {
  T part[kLanes] = {};
  int64_t c = 0;
  for (; c + kLanes <= C; c += kLanes)
    for (int j = 0; j < kLanes; ++j) {
      const T d = v[c + j] - shift;
      part[j] += square ? d * d : d;
    }
  T s = T(0);
  for (int j = 0; j < kLanes; ++j) s += part[j];
  for (; c < C; ++c) {
    const T d = v[c] - shift;
    s += square ? d * d : d;
  }
  return s;
}

template <typename T>
inline __attribute__((always_inline)) void layer_norm_row(T* v, int64_t C, const T* gamma, const T* beta, T eps) {
  const T mean = lane_sum(v, C, T(0), false) / T(C);
  const T rstd = T(1) / std::sqrt(lane_sum(v, C, mean, true) / T(C) + eps);
  for (int64_t c = 0; c < C; ++c) v[c] = (v[c] - mean) * rstd * gamma[c] + beta[c];
}

// v[(oy - oy0) * 2Z + oz, :] for output rows oy0 <= oy < oy1 of plane (b, ox), normalised;
// row: scratch of Z * C (+ 2 * 2Z for the float path's per-voxel statistics).
template <typename T>
inline __attribute__((always_inline)) void tile_rows(const Head<T>& h, int64_t b, int64_t ox, int64_t oy0,
                                                     int64_t oy1, T* row, T* v) {
  const int64_t Y = h.Y, Z = h.Z, C = h.C, ZC = Z * C, OZ = 2 * Z;
  const auto tx = head::taps<T>(ox, h.X, 2 * h.X);
  for (int64_t oy = oy0; oy < oy1; ++oy) {
    const auto ty = head::taps<T>(oy, Y, 2 * Y);
    const auto [p00, p01, p10, p11] = source_rows(h, b, tx, ty);
    for (int64_t q = 0; q < ZC; ++q)
      row[q] = tx.l0 * (ty.l0 * p00[q] + ty.l1 * p01[q]) + tx.l1 * (ty.l0 * p10[q] + ty.l1 * p11[q]);
    T* vy = v + (oy - oy0) * OZ * C;
    for (int64_t oz = 0; oz < OZ; ++oz) {
      const auto tz = head::taps<T>(oz, Z, OZ);
      const T* r0 = row + tz.i0 * C;
      const T* r1 = row + tz.i1 * C;
      T* vv = vy + oz * C;
      for (int64_t c = 0; c < C; ++c) vv[c] = tz.l0 * r0[c] + tz.l1 * r1[c];
      layer_norm_row(vv, C, h.gamma, h.beta, h.eps);
    }
  }
}

// float32 with C a multiple of 8: the same tile in vectors of 8, and the Linear in
// register blocks of MR rows x NV vectors of outputs (weight [C, Kp], Kp = K rounded up to 8
// and zero-padded, bias likewise), written to out rows of stride K.
constexpr int kW = 8;
using V8 = VecOf<kW>::type;

inline __attribute__((always_inline)) float hsum(V8 v) {
  float s = 0.f;
  for (int j = 0; j < kW; ++j) s += v[j];
  return s;
}

inline __attribute__((always_inline)) void tile_rows_vec(const Head<float>& h, int64_t b, int64_t ox, int64_t oy0,
                                                         int64_t oy1, float* row, float* v) {
  const int64_t Y = h.Y, Z = h.Z, C = h.C, ZC = Z * C, OZ = 2 * Z;
  const auto tx = head::taps<float>(ox, h.X, 2 * h.X);
  for (int64_t oy = oy0; oy < oy1; ++oy) {
    const auto ty = head::taps<float>(oy, Y, 2 * Y);
    const auto [p00, p01, p10, p11] = source_rows(h, b, tx, ty);
    for (int64_t q = 0; q < ZC; q += kW)
      storev<kW>(row + q, tx.l0 * (ty.l0 * loadv<kW>(p00 + q) + ty.l1 * loadv<kW>(p01 + q)) +
                              tx.l1 * (ty.l0 * loadv<kW>(p10 + q) + ty.l1 * loadv<kW>(p11 + q)));
    // one z-line in passes over its voxels, so the per-voxel reductions, square roots and
    // divisions of neighbouring voxels overlap instead of waiting on each other
    float* vy = v + (oy - oy0) * OZ * C;
    float* mean = row + ZC;
    float* rstd = mean + OZ;
    for (int64_t oz = 0; oz < OZ; ++oz) {
      const auto tz = head::taps<float>(oz, Z, OZ);
      const float* r0 = row + tz.i0 * C;
      const float* r1 = row + tz.i1 * C;
      float* vv = vy + oz * C;
      V8 s = V8{};
      for (int64_t c = 0; c < C; c += kW) {
        const V8 t = tz.l0 * loadv<kW>(r0 + c) + tz.l1 * loadv<kW>(r1 + c);
        storev<kW>(vv + c, t);
        s += t;
      }
      mean[oz] = hsum(s) / (float)C;
    }
    for (int64_t oz = 0; oz < OZ; ++oz) {
      const float* vv = vy + oz * C;
      V8 q = V8{};
      for (int64_t c = 0; c < C; c += kW) {
        const V8 d = loadv<kW>(vv + c) - mean[oz];
        q += d * d;
      }
      rstd[oz] = hsum(q) / (float)C + h.eps;
    }
    for (int64_t oz = 0; oz < OZ; ++oz) rstd[oz] = 1.f / std::sqrt(rstd[oz]);
    for (int64_t oz = 0; oz < OZ; ++oz) {
      float* vv = vy + oz * C;
      const float m = mean[oz], r = rstd[oz];
      for (int64_t c = 0; c < C; c += kW)
        storev<kW>(vv + c, (loadv<kW>(vv + c) - m) * r * loadv<kW>(h.gamma + c) + loadv<kW>(h.beta + c));
    }
  }
}

template <int MR, int NV>
inline __attribute__((always_inline)) void linear_block(const float* v, int64_t C, const float* wt, int64_t ldw,
                                                        const float* bias, float* o, int64_t K, int64_t k0) {
  V8 acc[MR][NV];
  for (int n = 0; n < NV; ++n) {
    const V8 bv = loadv<kW>(bias + k0 + kW * n);
    for (int r = 0; r < MR; ++r) acc[r][n] = bv;
  }
  for (int64_t c = 0; c < C; ++c) {
    V8 wv[NV];
    for (int n = 0; n < NV; ++n) wv[n] = loadv<kW>(wt + c * ldw + k0 + kW * n);
    for (int r = 0; r < MR; ++r) {
      const float xv = v[r * C + c];
      for (int n = 0; n < NV; ++n) acc[r][n] += xv * wv[n];
    }
  }
  for (int r = 0; r < MR; ++r)
    for (int n = 0; n < NV; ++n) {
      const int64_t k = k0 + kW * n;
      float* dst = o + r * K + k;
      if (k + kW <= K) {
        storev<kW>(dst, acc[r][n]);
      } else {
        for (int j = 0; j < kW; ++j)
          if (k + j < K) dst[j] = acc[r][n][j];
      }
    }
}

template <int MR>
inline __attribute__((always_inline)) void linear_rows(const float* v, int64_t C, const float* wt, int64_t ldw,
                                                       const float* bias, float* o, int64_t K) {
  int64_t k0 = 0;
  for (; k0 + 3 * kW <= ldw; k0 += 3 * kW) linear_block<MR, 3>(v, C, wt, ldw, bias, o, K, k0);
  if (ldw - k0 == 2 * kW) linear_block<MR, 2>(v, C, wt, ldw, bias, o, K, k0);
  if (ldw - k0 == kW) linear_block<MR, 1>(v, C, wt, ldw, bias, o, K, k0);
}

// The whole float32 tile: upsample + normalise into v, then out rows = bias + v @ wt.
inline __attribute__((always_inline)) void tile_f32(const Head<float>& h, int64_t b, int64_t ox, int64_t oy0,
                                                    int64_t oy1, float* row, float* v, const float* wt,
                                                    int64_t ldw, const float* bias, float* o, int64_t K) {
  tile_rows_vec(h, b, ox, oy0, oy1, row, v);
  const int64_t n = (oy1 - oy0) * 2 * h.Z, C = h.C;
  constexpr int MR = 4;
  int64_t r = 0;
  for (; r + MR <= n; r += MR) linear_rows<MR>(v + r * C, C, wt, ldw, bias, o + r * K, K);
  for (; r < n; ++r) linear_rows<1>(v + r * C, C, wt, ldw, bias, o + r * K, K);
}

using tile_f32_fn = void (*)(const Head<float>&, int64_t, int64_t, int64_t, int64_t, float*, float*, const float*,
                             int64_t, const float*, float*, int64_t);

#define SGN_HEAD_VARIANT(NAME, TARGET)                                                                      \
  TARGET void tile_f32_##NAME(const Head<float>& h, int64_t b, int64_t ox, int64_t oy0, int64_t oy1,       \
                              float* row, float* v, const float* wt, int64_t ldw, const float* bias,       \
                              float* o, int64_t K) {                                                       \
    tile_f32(h, b, ox, oy0, oy1, row, v, wt, ldw, bias, o, K);                                             \
  }
SGN_HEAD_VARIANT(avx2, __attribute__((target("avx2,fma"))))
SGN_HEAD_VARIANT(base, )
#undef SGN_HEAD_VARIANT

tile_f32_fn pick_tile_f32() {
  static const bool has2 = cpu_avx2();
  return has2 ? &tile_f32_avx2 : &tile_f32_base;
}

template <typename T>
at::Tensor view(T* p, int64_t r, int64_t c) {
  return at::from_blob(p, {r, c}, at::TensorOptions().dtype(c10::CppTypeToScalarType<T>::value));
}

// Runs tile(b, ox, oy0, oy1, out rows, row, v) over the output's tiles in parallel: output
// y-rows oy0 <= oy < oy1 of plane (b, ox), whose out rows start at `out rows`; row
// [Z * C + 4Z] and v [rows * 2Z * C] are the thread's scratch.
template <typename T, typename F>
void for_each_tile(const Head<T>& h, int64_t B, int64_t K, T* out, const F& tile) {
  const int64_t OX = 2 * h.X, OY = 2 * h.Y, OZ = 2 * h.Z;
  const int64_t rows = std::max<int64_t>(1, kTileVoxels / OZ);
  const int64_t ny = (OY + rows - 1) / rows;
  at::parallel_for(0, B * OX * ny, 1, [&](int64_t t0, int64_t t1) {
    std::vector<T> row(h.Z * h.C + 2 * OZ), v(rows * OZ * h.C);
    for (int64_t t = t0; t < t1; ++t) {
      const int64_t b = t / (OX * ny), ox = t / ny % OX, oy0 = t % ny * rows, oy1 = std::min(OY, oy0 + rows);
      tile(b, ox, oy0, oy1, out + ((b * OX + ox) * OY + oy0) * OZ * K, row.data(), v.data());
    }
  });
}

// Any dtype and C: the generic tile, then one GEMM (single-threaded inside the parallel region).
template <typename T>
void upsample_head_generic(const Head<T>& h, const at::Tensor& weight, const T* bias, T* out, int64_t B, int64_t K) {
  const at::Tensor wt = weight.t().contiguous();  // [C, K]
  for_each_tile(h, B, K, out, [&](int64_t b, int64_t ox, int64_t oy0, int64_t oy1, T* o, T* row, T* v) {
    tile_rows(h, b, ox, oy0, oy1, row, v);
    const int64_t n = (oy1 - oy0) * 2 * h.Z;
    at::Tensor O = view(o, n, K);
    at::mm_out(O, view(v, n, h.C), wt);
    for (int64_t r = 0; r < n; ++r)
      for (int64_t k = 0; k < K; ++k) o[r * K + k] += bias[k];
  });
}

void upsample_head_f32(const Head<float>& h, const at::Tensor& weight, const at::Tensor& bias, float* out,
                       int64_t B, int64_t K) {
  const int64_t Kp = (K + kW - 1) / kW * kW;
  at::Tensor wt = at::zeros({h.C, Kp}, weight.options());
  wt.narrow(1, 0, K).copy_(weight.t());
  at::Tensor bp = at::zeros({Kp}, bias.options());
  bp.narrow(0, 0, K).copy_(bias);
  const float* w = wt.data_ptr<float>();
  const float* bb = bp.data_ptr<float>();
  const tile_f32_fn tile = pick_tile_f32();
  for_each_tile(h, B, K, out, [&](int64_t b, int64_t ox, int64_t oy0, int64_t oy1, float* o, float* row, float* v) {
    tile(h, b, ox, oy0, oy1, row, v, w, Kp, bb, o, K);
  });
}

template <typename T>
void upsample_head_dispatch(const Head<T>& h, const at::Tensor& weight, const at::Tensor& bias, T* out, int64_t B,
                            int64_t K) {
  upsample_head_generic(h, weight, bias.data_ptr<T>(), out, B, K);
}

void upsample_head_dispatch(const Head<float>& h, const at::Tensor& weight, const at::Tensor& bias, float* out,
                            int64_t B, int64_t K) {
  if (h.C % kW == 0) return upsample_head_f32(h, weight, bias, out, B, K);
  upsample_head_generic(h, weight, bias.data_ptr<float>(), out, B, K);
}

}  // namespace

at::Tensor upsample_head_cpu(const at::Tensor& x, const at::Tensor& norm_weight, const at::Tensor& norm_bias,
                             const at::Tensor& weight, const at::Tensor& bias, double eps) {
  check_upsample_head_args(x, norm_weight, norm_bias, weight, bias);
  const int64_t B = x.size(0), X = x.size(1), Y = x.size(2), Z = x.size(3), C = x.size(4), K = weight.size(0);
  at::Tensor out = at::empty({B, 2 * X, 2 * Y, 2 * Z, K}, x.options());
  if (out.numel() == 0) return out;
  TORCH_CHECK(C > 0, "sgn: upsample_head needs at least one feature channel");
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "upsample_head_cpu", [&] {
    const Head<scalar_t> h{x.data_ptr<scalar_t>(), norm_weight.data_ptr<scalar_t>(), norm_bias.data_ptr<scalar_t>(),
                           X, Y, Z, C, (scalar_t)eps};
    upsample_head_dispatch(h, weight, bias, out.data_ptr<scalar_t>(), B, K);
  });
  return out;
}

}  // namespace sgn

TORCH_LIBRARY_IMPL(sgn, CPU, m) { m.impl("upsample_head", &sgn::upsample_head_cpu); }
