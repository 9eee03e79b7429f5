// The fused BatchNorm (+ ReLU) on the CPU, rows of [N, C] features (the layout of sparse
// features: a channel is a column). Rows go in chunks of about 8k values whose size depends on C
// alone; a chunk's per-channel sums run in row order (the statistics in double, the gradient sums
// in T over 64-row blocks added in double), and the chunks' partials are merged in chunk order, so
// the result is the same for any thread count and any vector width. The statistics are two-pass
// per chunk (its mean, then its squared deviations, while the chunk is in cache) merged with
// Chan's formula. The forward reads x twice (statistics, output) and writes y
// once; the backward reads the gradient, x and y twice and writes the input gradient once. torch's
// BatchNorm1d + ReLU pass over the data twice as often and write two temporaries more.
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <cmath>
#include <tuple>
#include <type_traits>
#include <vector>

#include "common/cpu_isa.h"
#include "norm/batch_norm.h"

namespace sgn {

namespace {

#define SGN_ALWAYS inline __attribute__((always_inline))

constexpr int64_t kChunkValues = 8192;

int64_t chunk_rows(int64_t C) { return std::max<int64_t>(16, kChunkValues / std::max<int64_t>(C, 1)); }

// The row kernels take the channel count as a tag, Int<C> for the common counts (the inner loop
// unrolled, the accumulators in registers) and Int<0> for any other (read from the argument), and
// the ReLU / training choices as Bool<> tags.
template <int V>
using Int = std::integral_constant<int, V>;
template <bool B>
using Bool = std::integral_constant<bool, B>;

// A chunk's moments: mean[c] and m2[c] (sum of squared deviations from it) over rows [0, n), two
// passes, summed in double.
template <typename CC, typename T>
SGN_ALWAYS void moments_rows(CC, const T* __restrict__ x, int64_t n, int64_t Cr, double* __restrict__ mean,
                             double* __restrict__ m2) {
  const int64_t C = CC::value ? CC::value : Cr;
  for (int64_t c = 0; c < C; ++c) mean[c] = 0.0, m2[c] = 0.0;
  for (int64_t r = 0; r < n; ++r)
    for (int64_t c = 0; c < C; ++c) mean[c] += (double)x[r * C + c];
  for (int64_t c = 0; c < C; ++c) mean[c] /= (double)n;
  for (int64_t r = 0; r < n; ++r)
    for (int64_t c = 0; c < C; ++c) {
      const double d = (double)x[r * C + c] - mean[c];
      m2[c] += d * d;
    }
}

template <typename CC, typename RELU, typename T>
SGN_ALWAYS void apply_rows(CC, RELU, const T* __restrict__ x, T* __restrict__ y, int64_t n, int64_t Cr,
                           const T* __restrict__ scale, const T* __restrict__ shift) {
  const int64_t C = CC::value ? CC::value : Cr;
  for (int64_t r = 0; r < n; ++r)
    for (int64_t c = 0; c < C; ++c) y[r * C + c] = norm::apply(x[r * C + c], scale[c], shift[c], RELU::value);
}

// A chunk's gradient sums: sg[c] = sum of g', sgx[c] = sum of g' * (x - mean), g' the gradient
// through the ReLU; in blocks of kSumRows rows summed in T (acc: [2C] scratch), the blocks in double
// (a conditional conversion to double in the row loop does not vectorise).
constexpr int64_t kSumRows = 64;

template <typename CC, typename RELU, typename T>
SGN_ALWAYS void grad_sums_rows(CC, RELU, const T* __restrict__ g, const T* __restrict__ x, const T* __restrict__ y,
                               int64_t n, int64_t Cr, const T* __restrict__ mean, double* __restrict__ sg,
                               double* __restrict__ sgx, T* __restrict__ acc) {
  const int64_t C = CC::value ? CC::value : Cr;
  for (int64_t c = 0; c < C; ++c) sg[c] = 0.0, sgx[c] = 0.0;
  T* __restrict__ ag = acc;
  T* __restrict__ agx = acc + C;
  for (int64_t r0 = 0; r0 < n; r0 += kSumRows) {
    for (int64_t c = 0; c < C; ++c) ag[c] = T(0), agx[c] = T(0);
    const int64_t r1 = std::min(n, r0 + kSumRows);
    for (int64_t r = r0; r < r1; ++r)
      for (int64_t c = 0; c < C; ++c) {
        const int64_t i = r * C + c;
        const T gv = norm::relu_grad(g[i], y[i], RELU::value);
        ag[c] += gv;
        agx[c] += gv * (x[i] - mean[c]);
      }
    for (int64_t c = 0; c < C; ++c) sg[c] += (double)ag[c], sgx[c] += (double)agx[c];
  }
}

// dx = g' * kg (+ (x - mean) * kx + kc with the batch's statistics).
template <typename CC, typename RELU, typename TRAIN, typename T>
SGN_ALWAYS void grad_apply_rows(CC, RELU, TRAIN, const T* __restrict__ g, const T* __restrict__ x,
                                const T* __restrict__ y, T* __restrict__ dx, int64_t n, int64_t Cr,
                                const T* __restrict__ mean, const T* __restrict__ kg, const T* __restrict__ kx,
                                const T* __restrict__ kc) {
  const int64_t C = CC::value ? CC::value : Cr;
  for (int64_t r = 0; r < n; ++r)
    for (int64_t c = 0; c < C; ++c) {
      const int64_t i = r * C + c;
      const T gv = norm::relu_grad(g[i], y[i], RELU::value);
      dx[i] = TRAIN::value ? gv * kg[c] + ((x[i] - mean[c]) * kx[c] + kc[c]) : gv * kg[c];
    }
}

template <typename T>
struct Kernels {
  void (*moments)(const T*, int64_t, int64_t, double*, double*);
  void (*apply)(const T*, T*, int64_t, int64_t, const T*, const T*, bool);
  void (*grad_sums)(const T*, const T*, const T*, int64_t, int64_t, const T*, double*, double*, T*, bool);
  void (*grad_apply)(const T*, const T*, const T*, T*, int64_t, int64_t, const T*, const T*, const T*, const T*,
                     bool, bool);
};

// F(channel tag, ...) for the channel count C in scope.
#define SGN_BN_BY_C(F, ...)                          \
  switch (C) {                                       \
    case 16: return F(Int<16>{}, __VA_ARGS__);       \
    case 32: return F(Int<32>{}, __VA_ARGS__);       \
    case 64: return F(Int<64>{}, __VA_ARGS__);       \
    case 128: return F(Int<128>{}, __VA_ARGS__);     \
    default: return F(Int<0>{}, __VA_ARGS__);        \
  }

// One set of kernels per instruction set; the channel count and the bools pick the row kernel
// once per chunk.
#define SGN_BN_VARIANT(NAME, TARGET)                                                                              \
  template <typename T>                                                                                           \
  TARGET void moments_##NAME(const T* x, int64_t n, int64_t C, double* mean, double* m2) {                        \
    SGN_BN_BY_C(moments_rows, x, n, C, mean, m2)                                                                  \
  }                                                                                                               \
  template <typename T>                                                                                           \
  TARGET void apply_##NAME(const T* x, T* y, int64_t n, int64_t C, const T* scale, const T* shift, bool relu) {   \
    if (relu) {                                                                                                   \
      SGN_BN_BY_C(apply_rows, Bool<true>{}, x, y, n, C, scale, shift)                                             \
    }                                                                                                             \
    SGN_BN_BY_C(apply_rows, Bool<false>{}, x, y, n, C, scale, shift)                                              \
  }                                                                                                               \
  template <typename T>                                                                                           \
  TARGET void grad_sums_##NAME(const T* g, const T* x, const T* y, int64_t n, int64_t C, const T* mean,           \
                               double* sg, double* sgx, T* acc, bool relu) {                                      \
    if (relu) {                                                                                                   \
      SGN_BN_BY_C(grad_sums_rows, Bool<true>{}, g, x, y, n, C, mean, sg, sgx, acc)                                \
    }                                                                                                             \
    SGN_BN_BY_C(grad_sums_rows, Bool<false>{}, g, x, y, n, C, mean, sg, sgx, acc)                                 \
  }                                                                                                               \
  template <typename T>                                                                                           \
  TARGET void grad_apply_##NAME(const T* g, const T* x, const T* y, T* dx, int64_t n, int64_t C, const T* mean,   \
                                const T* kg, const T* kx, const T* kc, bool relu, bool train) {                   \
    if (train && relu) {                                                                                          \
      SGN_BN_BY_C(grad_apply_rows, Bool<true>{}, Bool<true>{}, g, x, y, dx, n, C, mean, kg, kx, kc)               \
    }                                                                                                             \
    if (train) {                                                                                                  \
      SGN_BN_BY_C(grad_apply_rows, Bool<false>{}, Bool<true>{}, g, x, y, dx, n, C, mean, kg, kx, kc)              \
    }                                                                                                             \
    if (relu) {                                                                                                   \
      SGN_BN_BY_C(grad_apply_rows, Bool<true>{}, Bool<false>{}, g, x, y, dx, n, C, mean, kg, kx, kc)              \
    }                                                                                                             \
    SGN_BN_BY_C(grad_apply_rows, Bool<false>{}, Bool<false>{}, g, x, y, dx, n, C, mean, kg, kx, kc)               \
  }                                                                                                               \
  template <typename T>                                                                                           \
  Kernels<T> kernels_##NAME() {                                                                                   \
    return {&moments_##NAME<T>, &apply_##NAME<T>, &grad_sums_##NAME<T>, &grad_apply_##NAME<T>};                   \
  }
SGN_BN_VARIANT(avx512, __attribute__((target("avx512f,avx512vl,avx2,fma"))))
SGN_BN_VARIANT(avx2, __attribute__((target("avx2,fma"))))
SGN_BN_VARIANT(base, )
#undef SGN_BN_VARIANT
#undef SGN_BN_BY_C

template <typename T>
const Kernels<T>& kernels() {
  static const Kernels<T> k = cpu_avx512() ? kernels_avx512<T>() : cpu_avx2() ? kernels_avx2<T>() : kernels_base<T>();
  return k;
}

int64_t num_chunks(int64_t N, int64_t C) { return (N + chunk_rows(C) - 1) / chunk_rows(C); }

// fn(chunk, first row, rows) over the chunks of N rows, in parallel.
template <typename F>
void for_each_chunk(int64_t N, int64_t C, const F& fn) {
  const int64_t rows = chunk_rows(C);
  at::parallel_for(0, num_chunks(N, C), 1, [&](int64_t k0, int64_t k1) {
    for (int64_t k = k0; k < k1; ++k) fn(k, k * rows, std::min(rows, N - k * rows));
  });
}

template <typename T>
const T* data_or_null(const c10::optional<at::Tensor>& t) {
  return t ? t->data_ptr<T>() : nullptr;
}

template <typename T>
void forward(const at::Tensor& x, const c10::optional<at::Tensor>& weight, const c10::optional<at::Tensor>& bias,
             const c10::optional<at::Tensor>& running_mean, const c10::optional<at::Tensor>& running_var,
             bool training, double momentum, double eps, bool relu, at::Tensor& y, at::Tensor& mean_out,
             at::Tensor& invstd_out) {
  const int64_t N = x.size(0), C = x.size(1);
  const Kernels<T>& k = kernels<T>();
  const T* xp = x.data_ptr<T>();
  std::vector<double> mean(C, 0.0), var(C, 0.0);  // var: biased (training) / running (eval)
  if (training) {
    const int64_t chunks = num_chunks(N, C);
    std::vector<double> part_mean(chunks * C), part_m2(chunks * C);
    for_each_chunk(N, C, [&](int64_t ch, int64_t r0, int64_t n) {
      k.moments(xp + r0 * C, n, C, part_mean.data() + ch * C, part_m2.data() + ch * C);
    });
    const int64_t rows = chunk_rows(C);
    for (int64_t c = 0; c < C; ++c) {
      double cnt = 0.0, m = 0.0, m2 = 0.0;
      for (int64_t ch = 0; ch < chunks; ++ch)
        norm::merge_moments(cnt, m, m2, (double)std::min(rows, N - ch * rows), part_mean[ch * C + c],
                            part_m2[ch * C + c]);
      mean[c] = m, var[c] = N > 0 ? m2 / (double)N : 0.0;
      // the running statistics, as torch's: the unbiased variance, momentum-weighted
      if (running_mean && N > 0) {
        T* rm = running_mean->data_ptr<T>();
        T* rv = running_var->data_ptr<T>();
        const double unbiased = N > 1 ? m2 / (double)(N - 1) : NAN;
        rm[c] = (T)(momentum * m + (1.0 - momentum) * (double)rm[c]);
        rv[c] = (T)(momentum * unbiased + (1.0 - momentum) * (double)rv[c]);
      }
    }
  } else {
    const T* rm = running_mean->data_ptr<T>();
    const T* rv = running_var->data_ptr<T>();
    for (int64_t c = 0; c < C; ++c) mean[c] = (double)rm[c], var[c] = (double)rv[c];
  }
  const T* w = data_or_null<T>(weight);
  const T* b = data_or_null<T>(bias);
  std::vector<T> scale(C), shift(C);
  T* mo = mean_out.data_ptr<T>();
  T* io = invstd_out.data_ptr<T>();
  for (int64_t c = 0; c < C; ++c) {
    const T invstd = (T)(1.0 / std::sqrt(var[c] + eps));
    mo[c] = (T)mean[c], io[c] = invstd;
    scale[c] = w ? invstd * w[c] : invstd;
    shift[c] = (b ? b[c] : T(0)) - mo[c] * scale[c];
  }
  T* yp = y.data_ptr<T>();
  for_each_chunk(N, C, [&](int64_t, int64_t r0, int64_t n) {
    k.apply(xp + r0 * C, yp + r0 * C, n, C, scale.data(), shift.data(), relu);
  });
}

template <typename T>
void backward(const at::Tensor& grad, const at::Tensor& x, const at::Tensor& y, const c10::optional<at::Tensor>& weight,
              const at::Tensor& mean_t, const at::Tensor& invstd_t, bool training, bool relu, bool need_input,
              bool need_params, at::Tensor& dx, at::Tensor& dw, at::Tensor& db) {
  const int64_t N = x.size(0), C = x.size(1);
  const Kernels<T>& k = kernels<T>();
  const T *gp = grad.data_ptr<T>(), *xp = x.data_ptr<T>(), *yp = y.data_ptr<T>();
  const T* w = data_or_null<T>(weight);
  const T* mean = mean_t.data_ptr<T>();
  const T* invstd = invstd_t.data_ptr<T>();
  std::vector<double> sg(C, 0.0), sgx(C, 0.0);
  if (training || need_params) {
    const int64_t chunks = num_chunks(N, C);
    std::vector<double> part_g(chunks * C), part_gx(chunks * C);
    for_each_chunk(N, C, [&](int64_t ch, int64_t r0, int64_t n) {
      std::vector<T> acc(2 * C);
      k.grad_sums(gp + r0 * C, xp + r0 * C, yp + r0 * C, n, C, mean, part_g.data() + ch * C,
                  part_gx.data() + ch * C, acc.data(), relu);
    });
    for (int64_t ch = 0; ch < chunks; ++ch)
      for (int64_t c = 0; c < C; ++c) sg[c] += part_g[ch * C + c], sgx[c] += part_gx[ch * C + c];
  }
  if (need_params) {
    T* dwp = dw.data_ptr<T>();
    T* dbp = db.data_ptr<T>();
    for (int64_t c = 0; c < C; ++c) dwp[c] = (T)(sgx[c] * (double)invstd[c]), dbp[c] = (T)sg[c];
  }
  if (!need_input) return;
  // training: dx = (g' - mean(g') - (x - mean) * invstd^2 * mean(g' (x - mean))) * invstd * w
  std::vector<T> kg(C), kx(C), kc(C);
  for (int64_t c = 0; c < C; ++c) {
    const double a = (double)invstd[c] * (w ? (double)w[c] : 1.0), is = (double)invstd[c];
    kg[c] = (T)a;
    kx[c] = N > 0 ? (T)(-a * is * is * sgx[c] / (double)N) : T(0);
    kc[c] = N > 0 ? (T)(-a * sg[c] / (double)N) : T(0);
  }
  T* dxp = dx.data_ptr<T>();
  for_each_chunk(N, C, [&](int64_t, int64_t r0, int64_t n) {
    k.grad_apply(gp + r0 * C, xp + r0 * C, yp + r0 * C, dxp + r0 * C, n, C, mean, kg.data(), kx.data(), kc.data(),
                 relu, training);
  });
}

}  // namespace

std::tuple<at::Tensor, at::Tensor, at::Tensor> batch_norm_relu_cpu(
    const at::Tensor& x, const c10::optional<at::Tensor>& weight, const c10::optional<at::Tensor>& bias,
    const c10::optional<at::Tensor>& running_mean, const c10::optional<at::Tensor>& running_var, bool training,
    double momentum, double eps, bool relu) {
  check_batch_norm_relu_args(x, weight, bias, running_mean, running_var, training);
  at::Tensor y = at::empty_like(x), mean = at::empty({x.size(1)}, x.options()),
             invstd = at::empty({x.size(1)}, x.options());
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "batch_norm_relu_cpu", [&] {
    forward<scalar_t>(x, weight, bias, running_mean, running_var, training, momentum, eps, relu, y, mean, invstd);
  });
  return {y, mean, invstd};
}

std::tuple<at::Tensor, at::Tensor, at::Tensor> batch_norm_relu_backward_cpu(
    const at::Tensor& grad, const at::Tensor& x, const at::Tensor& y, const c10::optional<at::Tensor>& weight,
    const at::Tensor& mean, const at::Tensor& invstd, bool training, bool relu, bool need_input, bool need_params) {
  check_batch_norm_relu_backward_args(grad, x, y, weight, mean, invstd);
  const bool params = need_params && weight.has_value();
  at::Tensor dx = need_input ? at::empty_like(x) : at::empty({0}, x.options());
  at::Tensor dw = at::empty({params ? x.size(1) : 0}, x.options()), db = at::empty_like(dw);
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "batch_norm_relu_backward_cpu", [&] {
    backward<scalar_t>(grad, x, y, weight, mean, invstd, training, relu, need_input, params, dx, dw, db);
  });
  return {dx, dw, db};
}

}  // namespace sgn

TORCH_LIBRARY_IMPL(sgn, CPU, m) {
  m.impl("batch_norm_relu", &sgn::batch_norm_relu_cpu);
  m.impl("batch_norm_relu_backward", &sgn::batch_norm_relu_backward_cpu);
}
