// Sparse convolution on the CPU, deterministic by construction: outputs are split into
// fixed tiles (independent of the thread count); each tile accumulates its offsets in
// order; no two threads ever write the same row; no float atomics.
#include <ATen/OpMathType.h>

#include <cstring>
#include <exception>
#include <mutex>
#include <type_traits>

#ifdef _OPENMP
#include <omp.h>
#endif

#include <ATen/Parallel.h>
#include <torch/library.h>

#include "common/cpu_isa.h"
#include "conv/blocked_cpu.h"
#include "conv/conv.h"
#include "conv/conv_rules.h"
#include "conv/im2col_gemm.h"

namespace sgn {

namespace {

constexpr int64_t kTileRows = 256;     // output rows per tile of the GEMM path

template <typename T>
inline at::Tensor view(const T* p, int64_t r, int64_t c) {
  return at::from_blob(const_cast<T*>(p), {r, c}, at::TensorOptions().dtype(c10::CppTypeToScalarType<T>::value));
}

// c[m, n] = a[m, k] @ b[k, n]  (single-threaded inside a parallel region)
template <typename T>
inline void mm_into(const T* a, int64_t m, int64_t k, const T* b, int64_t n, T* c) {
  auto C = view(c, m, n);
  at::mm_out(C, view(a, m, k), view(b, k, n));
}

// c[k, n] += a[m, k]^T @ b[m, n], reduced over fixed blocks of kReduceRows rows in order:
// BLAS may split a long reduction across threads differently with the thread count
// (seen with MKL), so each GEMM gets a short one and the blocks are summed here.
constexpr int64_t kReduceRows = 128;
template <typename T>
inline void addmm_tn(const T* a, int64_t m, int64_t k, const T* b, int64_t n, T* c, std::vector<T>& tmp) {
  tmp.resize(k * n);
  auto Tmp = view(tmp.data(), k, n);
  for (int64_t r0 = 0; r0 < m; r0 += kReduceRows) {
    const int64_t nr = std::min(kReduceRows, m - r0);
    at::mm_out(Tmp, view(a + r0 * k, nr, k).t(), view(b + r0 * n, nr, n));
    for (int64_t q = 0; q < k * n; ++q) c[q] += tmp[q];
  }
}

// Runs f(0..n-1) inside an OpenMP team of at::get_num_threads() threads, even when n == 1,
// so that BLAS calls inside f always run single-threaded: a multi-threaded GEMM may split
// its reduction differently with the thread count, and results would not be bit-identical.
template <typename F>
void run_chunks(int64_t n, const F& f) {
  std::exception_ptr err;
  std::mutex mu;
#ifdef _OPENMP
#pragma omp parallel for schedule(dynamic, 1) num_threads(at::get_num_threads())
#endif
  for (int64_t i = 0; i < n; ++i) {
    try {
      f(i);
    } catch (...) {
      std::lock_guard<std::mutex> lock(mu);
      if (!err) err = std::current_exception();
    }
  }
  if (err) std::rethrow_exception(err);
}

// -------------------------------------------------------------------- tiled GEMM path
template <typename scalar_t>
void forward_gemm(const scalar_t* x, const scalar_t* w, const scalar_t* bias, const int32_t* nbr, scalar_t* out,
                  int64_t n_out, int64_t K, int64_t cin, int64_t cout, int64_t centre, bool reverse) {
  using acc_t = at::opmath_type<scalar_t>;
  if (K == 1 && centre == 0) {  // a 1x1x1 submanifold conv is one GEMM, in big row blocks
    constexpr int64_t kRows = 4096;
    run_chunks((n_out + kRows - 1) / kRows, [&](int64_t blk) {
      const int64_t r0 = blk * kRows, nr = std::min(kRows, n_out - r0);
      mm_into(x + r0 * cin, nr, cin, w, cout, out + r0 * cout);
      if (bias)
        for (int64_t r = 0; r < nr; ++r)
          for (int64_t c = 0; c < cout; ++c) out[(r0 + r) * cout + c] += bias[c];
    });
    return;
  }
  const int64_t n_tiles = (n_out + kTileRows - 1) / kTileRows;
  run_chunks(n_tiles, [&](int64_t tile) {
    thread_local std::vector<scalar_t> gbuf, rbuf;
    thread_local std::vector<acc_t> acc;
    thread_local std::vector<int32_t> rows;
    gbuf.resize(kTileRows * cin); rbuf.resize(kTileRows * cout); acc.resize(kTileRows * cout); rows.resize(kTileRows);
    {
      const int64_t r0 = tile * kTileRows, nr = std::min(kTileRows, n_out - r0);
      for (int64_t r = 0; r < nr; ++r)
        for (int64_t c = 0; c < cout; ++c) acc[r * cout + c] = bias ? (acc_t)bias[c] : acc_t(0);
      for (int64_t k = 0; k < K; ++k) {
        const scalar_t* wk = w + k * cin * cout;
        if (k == centre) {
          mm_into(x + r0 * cin, nr, cin, wk, cout, rbuf.data());
          for (int64_t q = 0; q < nr * cout; ++q) acc[q] += (acc_t)rbuf[q];
          continue;
        }
        int64_t cnt = 0;
        for (int64_t r = 0; r < nr; ++r) {
          const int32_t j = nbr[(r0 + r) * K + (reverse ? K - 1 - k : k)];
          if (j < 0) continue;
          rows[cnt] = (int32_t)r;
          std::memcpy(gbuf.data() + cnt * cin, x + (int64_t)j * cin, sizeof(scalar_t) * cin);
          ++cnt;
        }
        if (cnt == 0) continue;
        mm_into(gbuf.data(), cnt, cin, wk, cout, rbuf.data());
        for (int64_t q = 0; q < cnt; ++q) {
          acc_t* a = acc.data() + (int64_t)rows[q] * cout;
          const scalar_t* s = rbuf.data() + q * cout;
          for (int64_t c = 0; c < cout; ++c) a[c] += (acc_t)s[c];
        }
      }
      scalar_t* o = out + r0 * cout;
      for (int64_t q = 0; q < nr * cout; ++q) o[q] = (scalar_t)acc[q];
    }
  });
}

template <typename scalar_t>
void weight_grad_gemm(const scalar_t* x, const scalar_t* g, const int32_t* nbr, scalar_t* gw, int64_t n_out,
                      int64_t K, int64_t cin, int64_t cout, int64_t centre) {
  const int64_t n_chunks = (n_out + kGradChunk - 1) / kGradChunk;
  const int64_t wsize = K * cin * cout;
  std::vector<scalar_t> partial(n_chunks * wsize, scalar_t(0));
  run_chunks(n_chunks, [&](int64_t ch) {
    thread_local std::vector<scalar_t> xb, gb, tmp;
    xb.resize(kGradChunk * cin); gb.resize(kGradChunk * cout);
    {
      const int64_t r0 = ch * kGradChunk, nr = std::min(kGradChunk, n_out - r0);
      scalar_t* pw = partial.data() + ch * wsize;
      for (int64_t k = 0; k < K; ++k) {
        if (k == centre) {
          addmm_tn(x + r0 * cin, nr, cin, g + r0 * cout, cout, pw + k * cin * cout, tmp);
          continue;
        }
        int64_t cnt = 0;
        for (int64_t r = r0; r < r0 + nr; ++r) {
          const int32_t j = nbr[r * K + k];
          if (j < 0) continue;
          std::memcpy(xb.data() + cnt * cin, x + (int64_t)j * cin, sizeof(scalar_t) * cin);
          std::memcpy(gb.data() + cnt * cout, g + r * cout, sizeof(scalar_t) * cout);
          ++cnt;
        }
        if (cnt) addmm_tn(xb.data(), cnt, cin, gb.data(), cout, pw + k * cin * cout, tmp);
      }
    }
  });
  // partial sums in chunk order: the result does not depend on the thread count
  at::parallel_for(0, wsize, 4096, [&](int64_t a, int64_t b) {
    for (int64_t q = a; q < b; ++q) {
      at::opmath_type<scalar_t> s = 0;
      for (int64_t ch = 0; ch < n_chunks; ++ch) s += partial[ch * wsize + q];
      gw[q] = (scalar_t)s;
    }
  });
}

// -------------------------------------------------------------------- fused row path
// One output row at a time, accumulators in registers: best when channels are few and
// the GEMM path would be bound by its gathers (the SVPN's 16 channels). float32 with
// Cout in {8, 16, 24, 32} uses vector kernels, the widest the CPU runs (AVX-512, AVX2+FMA
// or baseline; chosen at run time); other cases use the generic loop.

// Four independent accumulator sets over the input channels hide the FMA latency (one
// chain per output vector would wait on every previous FMA).
template <int W, int NV>
inline __attribute__((always_inline)) void fused_rows_f32(const float* x, const float* w, const float* bias,
                                                          const int32_t* nbr, float* out, int64_t i0, int64_t i1,
                                                          int64_t K, int64_t cin, bool reverse) {
  using V = typename VecOf<W>::type;
  constexpr int C = NV * W, U = 4;
  const int64_t cin_u = cin - cin % U;
  for (int64_t i = i0; i < i1; ++i) {
    V acc[U][NV];
    for (int u = 0; u < U; ++u)
      for (int v = 0; v < NV; ++v) acc[u][v] = V{};
    const int32_t* nb = nbr + i * K;
    for (int64_t k = 0; k < K; ++k) {
      const int32_t j = nb[reverse ? K - 1 - k : k];
      if (j < 0) continue;
      const float* xr = x + (int64_t)j * cin;
      const float* wk = w + k * cin * C;
      int64_t ci = 0;
      for (; ci < cin_u; ci += U)
        for (int u = 0; u < U; ++u) {
          const float xv = xr[ci + u];
          for (int v = 0; v < NV; ++v) acc[u][v] += xv * loadv<W>(wk + (ci + u) * C + W * v);
        }
      for (; ci < cin; ++ci) {
        const float xv = xr[ci];
        for (int v = 0; v < NV; ++v) acc[0][v] += xv * loadv<W>(wk + ci * C + W * v);
      }
    }
    for (int v = 0; v < NV; ++v) {
      V total = (acc[0][v] + acc[1][v]) + (acc[2][v] + acc[3][v]);
      if (bias) total += loadv<W>(bias + W * v);
      storev<W>(out + i * C + W * v, total);
    }
  }
}

// Weight gradient of one chunk of output rows into pw [K, cin, C]. With few input channels
// (cin in {8, 16}, at most 16 vectors) the [cin, C] block of an offset stays in registers while its pairs stream
// by (offset-major order); otherwise each pair updates the block in memory.
template <int W, int NV>
inline __attribute__((always_inline)) void fused_wgrad_f32(const float* x, const float* g, const int32_t* nbr,
                                                           float* pw, int64_t i0, int64_t i1, int64_t K,
                                                           int64_t cin) {
  using V = typename VecOf<W>::type;
  constexpr int C = NV * W;
  auto in_registers = [&](auto cin_c) {
    constexpr int CI = decltype(cin_c)::value;  // compile-time, so acc[] lives in registers
    for (int64_t k = 0; k < K; ++k) {
      V acc[CI * NV];
      for (int r = 0; r < CI * NV; ++r) acc[r] = V{};
      for (int64_t i = i0; i < i1; ++i) {
        const int32_t j = nbr[i * K + k];
        if (j < 0) continue;
        const float* xr = x + (int64_t)j * CI;
        for (int v = 0; v < NV; ++v) {
          const V gv = loadv<W>(g + i * C + W * v);
          for (int ci = 0; ci < CI; ++ci) acc[ci * NV + v] += xr[ci] * gv;
        }
      }
      float* pk = pw + k * CI * C;
      for (int ci = 0; ci < CI; ++ci)
        for (int v = 0; v < NV; ++v) storev<W>(pk + ci * C + W * v, loadv<W>(pk + ci * C + W * v) + acc[ci * NV + v]);
    }
  };
  if (NV == 1 && cin == 16) return in_registers(std::integral_constant<int, 16>{});
  if (NV <= 2 && cin == 8) return in_registers(std::integral_constant<int, 8>{});
  for (int64_t i = i0; i < i1; ++i) {
    V gv[NV];
    for (int v = 0; v < NV; ++v) gv[v] = loadv<W>(g + i * C + W * v);
    for (int64_t k = 0; k < K; ++k) {
      const int32_t j = nbr[i * K + k];
      if (j < 0) continue;
      const float* xr = x + (int64_t)j * cin;
      float* pk = pw + k * cin * C;
      for (int64_t ci = 0; ci < cin; ++ci) {
        const float xv = xr[ci];
        for (int v = 0; v < NV; ++v) storev<W>(pk + ci * C + W * v, loadv<W>(pk + ci * C + W * v) + xv * gv[v]);
      }
    }
  }
}

using rows_fn = void (*)(const float*, const float*, const float*, const int32_t*, float*, int64_t, int64_t,
                         int64_t, int64_t, bool);
using wgrad_fn = void (*)(const float*, const float*, const int32_t*, float*, int64_t, int64_t, int64_t, int64_t);

#define SGN_FUSED_VARIANT(NAME, TARGET)                                                                         \
  template <int W, int NV>                                                                                            \
  TARGET void rows_##NAME(const float* x, const float* w, const float* b, const int32_t* m, float* o,                 \
                          int64_t i0, int64_t i1, int64_t K, int64_t cin, bool rev) {                                 \
    fused_rows_f32<W, NV>(x, w, b, m, o, i0, i1, K, cin, rev);                                                        \
  }                                                                                                                   \
  template <int W, int NV>                                                                                            \
  TARGET void wgrad_##NAME(const float* x, const float* g, const int32_t* m, float* pw, int64_t i0,                   \
                           int64_t i1, int64_t K, int64_t cin) {                                                      \
    fused_wgrad_f32<W, NV>(x, g, m, pw, i0, i1, K, cin);                                                              \
  }
SGN_FUSED_VARIANT(avx512, __attribute__((target("avx512f,avx512vl,avx2,fma"))))
SGN_FUSED_VARIANT(avx2, __attribute__((target("avx2,fma"))))
SGN_FUSED_VARIANT(base, )
#undef SGN_FUSED_VARIANT

// The blocked kernels (blocked_cpu.h) compiled for one ISA: W floats per vector, blocks of up
// to MR rows x NV vectors (AVX-512: up to 24 of its 32 registers hold accumulators; AVX2: up to
// 12 of 16).
#define SGN_BLOCKED_VARIANT(NAME, TARGET, W_)                                                                         \
  template <int MR, int NV>                                                                                           \
  struct blocked_fwd_##NAME {                                                                                         \
    TARGET static void run(const float* x, int64_t ldx, const int32_t* js, const int32_t* rs, float* o, int64_t ldo,   \
                           const float* w, int64_t cin, int64_t ldw) {                                                \
      blocked::fwd_block<W_, MR, NV>(x, ldx, js, rs, o, ldo, w, cin, ldw);                                            \
    }                                                                                                                 \
    static blocked::fwd_fn get() { return &run; }                                                                     \
  };                                                                                                                  \
  template <int MR, int NV>                                                                                           \
  struct blocked_wgrad_##NAME {                                                                                       \
    TARGET static void run(const float* x, int64_t ldx, const float* g, int64_t ldg, const int32_t* cols,              \
                           const int32_t* rows, int64_t np, float* gw, int64_t ldw) {                                  \
      blocked::wgrad_block<W_, MR, NV>(x, ldx, g, ldg, cols, rows, np, gw, ldw);                                      \
    }                                                                                                                 \
    static blocked::wgrad_fn get() { return &run; }                                                                   \
  };
SGN_BLOCKED_VARIANT(avx512, __attribute__((target("avx512f,avx512vl,avx2,fma"))), 16)
SGN_BLOCKED_VARIANT(avx2, __attribute__((target("avx2,fma"))), 8)
#undef SGN_BLOCKED_VARIANT

// One column of each table per vector count nv: forward blocks of up to FMR rows, weight-gradient
// blocks of up to GMR input channels (narrow columns get taller blocks).
template <template <int, int> class Fwd, template <int, int> class Wgrad, int NV, int FMR, int GMR>
void fill_kernels(blocked::Kernels& k) {
  k.fwd_mr[NV - 1] = FMR, k.wgrad_mr[NV - 1] = GMR;
  blocked::fill_column<Fwd, FMR, NV>(k.fwd);
  blocked::fill_column<Wgrad, GMR, NV>(k.wgrad);
}

blocked::Kernels avx512_kernels() {
  blocked::Kernels k;
  k.W = 16, k.NV = 4;
  fill_kernels<blocked_fwd_avx512, blocked_wgrad_avx512, 1, 8, 16>(k);
  fill_kernels<blocked_fwd_avx512, blocked_wgrad_avx512, 2, 8, 12>(k);
  fill_kernels<blocked_fwd_avx512, blocked_wgrad_avx512, 3, 6, 8>(k);
  fill_kernels<blocked_fwd_avx512, blocked_wgrad_avx512, 4, 6, 6>(k);
  return k;
}

blocked::Kernels avx2_kernels() {
  blocked::Kernels k;
  k.W = 8, k.NV = 2;
  fill_kernels<blocked_fwd_avx2, blocked_wgrad_avx2, 1, 8, 12>(k);
  fill_kernels<blocked_fwd_avx2, blocked_wgrad_avx2, 2, 6, 6>(k);
  return k;
}

// The widest kernel this CPU runs for float32 with `cout` channels; null if none fits.
template <typename F>
F pick_fused(int64_t cout, const F (&avx512)[2], const F (&avx2)[4], const F (&base)[4]) {
  static const bool has512 = cpu_avx512();
  static const bool has2 = cpu_avx2();
  if (cout % 8 != 0 || cout > 32) return nullptr;
  if (has512 && cout % 16 == 0) return avx512[cout / 16 - 1];
  return (has2 ? avx2 : base)[cout / 8 - 1];
}

rows_fn pick_rows(int64_t cout) {
  static const rows_fn a512[2] = {rows_avx512<16, 1>, rows_avx512<16, 2>};
  static const rows_fn a2[4] = {rows_avx2<8, 1>, rows_avx2<8, 2>, rows_avx2<8, 3>, rows_avx2<8, 4>};
  static const rows_fn b[4] = {rows_base<8, 1>, rows_base<8, 2>, rows_base<8, 3>, rows_base<8, 4>};
  return pick_fused(cout, a512, a2, b);
}

wgrad_fn pick_wgrad(int64_t cout) {
  static const wgrad_fn a512[2] = {wgrad_avx512<16, 1>, wgrad_avx512<16, 2>};
  static const wgrad_fn a2[4] = {wgrad_avx2<8, 1>, wgrad_avx2<8, 2>, wgrad_avx2<8, 3>, wgrad_avx2<8, 4>};
  static const wgrad_fn b[4] = {wgrad_base<8, 1>, wgrad_base<8, 2>, wgrad_base<8, 3>, wgrad_base<8, 4>};
  return pick_fused(cout, a512, a2, b);
}

void forward_fused_f32(rows_fn fn, const float* x, const float* w, const float* bias, const int32_t* nbr,
                       float* out, int64_t n_out, int64_t K, int64_t cin, bool reverse) {
  at::parallel_for(0, n_out, 512, [&](int64_t a, int64_t b) { fn(x, w, bias, nbr, out, a, b, K, cin, reverse); });
}

template <typename scalar_t>
void forward_fused_any(const scalar_t* x, const scalar_t* w, const scalar_t* bias, const int32_t* nbr,
                       scalar_t* out, int64_t n_out, int64_t K, int64_t cin, int64_t cout, bool reverse) {
  using acc_t = at::opmath_type<scalar_t>;
  at::parallel_for(0, n_out, 512, [&](int64_t a, int64_t b) {
    std::vector<acc_t> acc(cout);
    for (int64_t i = a; i < b; ++i) {
      for (int64_t c = 0; c < cout; ++c) acc[c] = bias ? (acc_t)bias[c] : acc_t(0);
      const int32_t* nb = nbr + i * K;
      for (int64_t k = 0; k < K; ++k) {
        const int32_t j = nb[reverse ? K - 1 - k : k];
        if (j < 0) continue;
        const scalar_t* xr = x + (int64_t)j * cin;
        const scalar_t* wk = w + k * cin * cout;
        for (int64_t ci = 0; ci < cin; ++ci) {
          const acc_t xv = (acc_t)xr[ci];
          const scalar_t* wr = wk + ci * cout;
          for (int64_t c = 0; c < cout; ++c) acc[c] += xv * (acc_t)wr[c];
        }
      }
      scalar_t* o = out + i * cout;
      for (int64_t c = 0; c < cout; ++c) o[c] = (scalar_t)acc[c];
    }
  });
}

// Partial weight gradients per fixed chunk of output rows, summed in chunk order.
template <typename scalar_t>
void weight_grad_fused(const scalar_t* x, const scalar_t* g, const int32_t* nbr, scalar_t* gw, int64_t n_out,
                       int64_t K, int64_t cin, int64_t cout) {
  using acc_t = at::opmath_type<scalar_t>;
  const int64_t n_chunks = (n_out + kGradChunk - 1) / kGradChunk;
  const int64_t wsize = K * cin * cout;
  std::vector<acc_t> partial(n_chunks * wsize, acc_t(0));
  const wgrad_fn vec = std::is_same<scalar_t, float>::value ? pick_wgrad(cout) : nullptr;
  at::parallel_for(0, n_chunks, 1, [&](int64_t c0, int64_t c1) {
    for (int64_t ch = c0; ch < c1; ++ch) {
      acc_t* pw = partial.data() + ch * wsize;
      const int64_t r0 = ch * kGradChunk, r1 = std::min(n_out, (ch + 1) * kGradChunk);
      if (vec) {
        vec(reinterpret_cast<const float*>(x), reinterpret_cast<const float*>(g), nbr, reinterpret_cast<float*>(pw),
            r0, r1, K, cin);
        continue;
      }
      for (int64_t i = r0; i < r1; ++i) {
        const scalar_t* gr = g + i * cout;
        for (int64_t k = 0; k < K; ++k) {
          const int32_t j = nbr[i * K + k];
          if (j < 0) continue;
          const scalar_t* xr = x + (int64_t)j * cin;
          acc_t* pk = pw + k * cin * cout;
          for (int64_t ci = 0; ci < cin; ++ci) {
            const acc_t xv = (acc_t)xr[ci];
            acc_t* pr = pk + ci * cout;
            for (int64_t c = 0; c < cout; ++c) pr[c] += xv * (acc_t)gr[c];
          }
        }
      }
    }
  });
  at::parallel_for(0, wsize, 4096, [&](int64_t a, int64_t b) {
    for (int64_t q = a; q < b; ++q) {
      acc_t s = 0;
      for (int64_t ch = 0; ch < n_chunks; ++ch) s += partial[ch * wsize + q];
      gw[q] = (scalar_t)s;
    }
  });
}

// ------------------------------------------- the CUDA kernels' element code, on the host
}  // namespace

const blocked::Kernels* blocked::kernels() {
  static const Kernels* chosen = []() -> const Kernels* {
    static const Kernels a512 = avx512_kernels();
    static const Kernels a2 = avx2_kernels();
    if (cpu_avx512()) return &a512;
    if (cpu_avx2()) return &a2;
    return nullptr;
  }();
  return chosen;
}

namespace {
// algo 5 on request; algo 0 for float32 convs whose Cout is a multiple of the vector width
// (the narrow ones too: their blocks beat the fused row kernel, whose weights stream from L2
// per row once Cin x Cout x K outgrows L1, and whose branch per (row, offset) mispredicts),
// except a 1x1x1 submanifold forward (one GEMM: BLAS does it in big blocks).
bool use_blocked(const at::Tensor& x, int64_t cout, int64_t algo, bool plain_gemm) {
  const bool ok = x.scalar_type() == at::kFloat && blocked::usable(cout);
  if (algo == 5) {
    TORCH_CHECK(ok, "sgn: conv algo 5 (blocked) needs float32, a CPU with AVX2 + FMA and Cout a multiple of ",
                blocked::kernels() ? blocked::kernels()->W : 8, "; got ", x.scalar_type(), ", Cout ", cout);
    return true;
  }
  return algo == 0 && ok && !plain_gemm;
}

// Work items on OpenMP threads, dynamically scheduled (offsets differ in pair counts).
constexpr auto kRunChunks = [](int64_t n, const auto& f) { run_chunks(n, f); };
}  // namespace

at::Tensor conv_forward_cpu(const at::Tensor& x, const at::Tensor& weight, const c10::optional<at::Tensor>& bias,
                            const at::Tensor& nbr, int64_t centre, int64_t algo, bool reverse, bool check_map) {
  check_conv_args(x, weight, bias, nbr, centre);
  TORCH_CHECK(algo >= 0 && algo <= 5, "sgn: conv algo must be 0-5, got ", algo);
  if (check_map) check_map_entries(nbr, x.size(0), "features have " + std::to_string(x.size(0)) + " rows");
  const int64_t n_out = nbr.size(0), K = nbr.size(1), cin = weight.size(1), cout = weight.size(2);
  at::Tensor b;
  if (bias.has_value() && bias->defined()) b = bias->contiguous();
  if (algo == 4)
    return im2col_forward(x, weight, b, n_out, centre, reverse, [&](at::Tensor& col, int64_t r0, bool rev) {
      gather_rules(x, nbr, col, r0, rev);
    });
  auto out = at::empty({n_out, cout}, x.options());
  if (n_out == 0) return out;
  const bool fused = use_fused(cin, cout, algo);
  if (use_blocked(x, cout, algo, K == 1 && centre == 0)) {
    blocked::forward(*blocked::kernels(), x.data_ptr<float>(), weight.data_ptr<float>(),
                     b.defined() ? b.data_ptr<float>() : nullptr, nbr.data_ptr<int32_t>(), out.data_ptr<float>(),
                     n_out, K, cin, cout, reverse, at::get_num_threads(), kRunChunks);
    return out;
  }
  if (algo == 3) {
    forward_rules_fused(x, weight, b, nbr, out, reverse);
    return out;
  }
  AT_DISPATCH_FLOATING_TYPES_AND(at::kBFloat16, x.scalar_type(), "sgn_conv_forward", [&] {
    const scalar_t* xp = x.data_ptr<scalar_t>();
    const scalar_t* wp = weight.data_ptr<scalar_t>();
    const scalar_t* bp = b.defined() ? b.data_ptr<scalar_t>() : nullptr;
    const int32_t* mp = nbr.data_ptr<int32_t>();
    scalar_t* op = out.data_ptr<scalar_t>();
    if (!fused) {
      forward_gemm<scalar_t>(xp, wp, bp, mp, op, n_out, K, cin, cout, centre, reverse);
      return;
    }
    if (rows_fn vec = std::is_same<scalar_t, float>::value ? pick_rows(cout) : nullptr) {
      return forward_fused_f32(vec, reinterpret_cast<const float*>(xp), reinterpret_cast<const float*>(wp),
                               reinterpret_cast<const float*>(bp), mp, reinterpret_cast<float*>(op), n_out, K, cin,
                               reverse);
    }
    forward_fused_any<scalar_t>(xp, wp, bp, mp, op, n_out, K, cin, cout, reverse);
  });
  return out;
}

at::Tensor conv_weight_grad_cpu(const at::Tensor& x, const at::Tensor& grad_out, const at::Tensor& nbr,
                                int64_t centre, int64_t algo, bool check_map) {
  check_weight_grad_args(x, grad_out, nbr, centre);
  TORCH_CHECK(algo >= 0 && algo <= 5, "sgn: conv algo must be 0-5, got ", algo);
  if (check_map) check_map_entries(nbr, x.size(0), "features have " + std::to_string(x.size(0)) + " rows");
  const int64_t n_out = nbr.size(0), K = nbr.size(1), cin = x.size(1), cout = grad_out.size(1);
  if (algo == 4)
    return im2col_weight_grad(x, grad_out, K, centre, [&](at::Tensor& col, int64_t r0, bool rev) {
      gather_rules(x, nbr, col, r0, rev);
    });
  auto gw = at::zeros({K, cin, cout}, x.options());
  if (n_out == 0) return gw;
  const bool fused = use_fused(cin, cout, algo);
  if (use_blocked(x, cout, algo, false)) {
    blocked::weight_grad(*blocked::kernels(), x.data_ptr<float>(), grad_out.data_ptr<float>(),
                         nbr.data_ptr<int32_t>(), gw.data_ptr<float>(), n_out, K, cin, cout, at::get_num_threads(),
                         kRunChunks);
    return gw;
  }
  if (algo == 3) {
    weight_grad_rules_fused(x, grad_out, nbr, gw);
    return gw;
  }
  AT_DISPATCH_FLOATING_TYPES_AND(at::kBFloat16, x.scalar_type(), "sgn_conv_weight_grad", [&] {
    if (fused)
      weight_grad_fused<scalar_t>(x.data_ptr<scalar_t>(), grad_out.data_ptr<scalar_t>(), nbr.data_ptr<int32_t>(),
                                  gw.data_ptr<scalar_t>(), n_out, K, cin, cout);
    else
      weight_grad_gemm<scalar_t>(x.data_ptr<scalar_t>(), grad_out.data_ptr<scalar_t>(), nbr.data_ptr<int32_t>(),
                                 gw.data_ptr<scalar_t>(), n_out, K, cin, cout, centre);
  });
  return gw;
}

}  // namespace sgn

TORCH_LIBRARY_IMPL(sgn, CPU, m) {
  m.impl("conv_forward", &sgn::conv_forward_cpu);
  m.impl("conv_weight_grad", &sgn::conv_weight_grad_cpu);
}
