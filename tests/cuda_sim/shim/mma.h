// CUDA simulation stand-in for <mma.h>: the WMMA fragment API (nvcuda::wmma) for the shapes the
// kernels use: m16n16k16 with __half / __nv_bfloat16 inputs and m16n16k8 with tf32 inputs, float
// accumulators. A fragment holds its lane's share of the tile (element e of lane l is element
// l * num_elements + e of the tile in row-major order: code that assumes a layout of its own gets
// wrong values, and a tile written by other lanes than those that load it needs a barrier first); load / store / mma_sync are warp-synchronous calls of the whole warp with the same
// arguments (sgn_sim::warp_call), which check CUDA's rules: a 256-bit aligned tile and ldm a
// multiple of 16 bytes. mma_sync multiplies exactly (products of half, bfloat16 or tf32 values are
// exact in float) and adds in float, in k order; tf32 inputs are truncated to their 19 bits, as
// the tensor cores read them (wmma::__float_to_tf32 rounds to nearest first).
#pragma once

#include <c10/util/BFloat16.h>
#include <c10/util/Half.h>

#include <cstdint>
#include <cstring>
#include <type_traits>

#include "cuda_sim.h"

using __half = c10::Half;
using __nv_bfloat16 = c10::BFloat16;

namespace nvcuda::wmma {

struct matrix_a {};
struct matrix_b {};
struct accumulator {};
struct row_major {};
struct col_major {};
enum layout_t { mem_row_major, mem_col_major };
namespace precision {
struct tf32 {};
}  // namespace precision

namespace detail {

template <typename T>
struct storage {
  using type = T;
};
template <>
struct storage<precision::tf32> {
  using type = float;
};

template <typename Use, int M, int N, int K>
struct dims;
template <int M, int N, int K>
struct dims<matrix_a, M, N, K> {
  static constexpr int rows = M, cols = K;
};
template <int M, int N, int K>
struct dims<matrix_b, M, N, K> {
  static constexpr int rows = K, cols = N;
};
template <int M, int N, int K>
struct dims<accumulator, M, N, K> {
  static constexpr int rows = M, cols = N;
};

template <typename Use, int M, int N, int K, typename T>
constexpr bool supported() {
  if (M != 16 || N != 16) return false;
  if (std::is_same_v<Use, accumulator>) return std::is_same_v<T, float> && (K == 16 || K == 8);
  if (std::is_same_v<T, __half> || std::is_same_v<T, __nv_bfloat16>) return K == 16;
  return std::is_same_v<T, precision::tf32> && K == 8;
}

}  // namespace detail

template <typename Use, int M, int N, int K, typename T, typename Layout = void>
class fragment {
  static_assert(detail::supported<Use, M, N, K, T>(),
                "the CUDA simulation's WMMA has m16n16k16 (half, bfloat16) and m16n16k8 (tf32) with float accumulators");
  static_assert(std::is_same_v<Use, accumulator> == std::is_same_v<Layout, void>,
                "matrix_a / matrix_b fragments take row_major or col_major, accumulators no layout");

 public:
  using element_type = typename detail::storage<T>::type;
  using use = Use;
  using layout = Layout;
  static constexpr int rows = detail::dims<Use, M, N, K>::rows, cols = detail::dims<Use, M, N, K>::cols;
  static constexpr int num_elements = rows * cols / 32;
  element_type x[num_elements];
};

inline float __float_to_tf32(float v) {
  uint32_t u;
  std::memcpy(&u, &v, 4);
  if ((u & 0x7f800000u) != 0x7f800000u) u = (u + 0x1000u) & 0xffffe000u;  // to nearest, ties away from zero
  std::memcpy(&v, &u, 4);
  return v;
}

template <typename Frag, typename V>
void fill_fragment(Frag& f, const V& v) {
  for (int e = 0; e < Frag::num_elements; ++e) f.x[e] = static_cast<typename Frag::element_type>(v);
}

namespace detail {

// A tile's memory: global (a plain pointer) or shared (checked, each element by the lane that
// moves it).
template <typename E>
struct Mem {
  E* global = nullptr;
  sgn_sim::SharedAlloc* shared = nullptr;
  long long byte = 0;
  const void* address() const { return shared ? (const void*)(sgn_sim::shared_base(shared) + byte) : (const void*)global; }
  E read(long long i, int tid) const {
    if (!shared) return global[i];
    E v;
    std::memcpy(&v, sgn_sim::shared_access(shared, byte + i * (long long)sizeof(E), (int)sizeof(E), false, tid), sizeof(E));
    return v;
  }
  void write(long long i, E v, int tid) const {
    if (!shared) {
      global[i] = v;
      return;
    }
    std::memcpy(sgn_sim::shared_access(shared, byte + i * (long long)sizeof(E), (int)sizeof(E), true, tid), &v, sizeof(E));
  }
};
template <typename E>
Mem<std::remove_const_t<E>> mem(E* p) {
  return {const_cast<std::remove_const_t<E>*>(p), nullptr, 0};
}
template <typename E>
Mem<std::remove_const_t<E>> mem(sgn_sim::SharedPtr<E> p) {
  return {nullptr, p.alloc(), p.byte()};
}

template <typename Frag, typename E>
struct MoveOp {
  Frag* frag;
  Mem<E> mem;
  unsigned int ldm;
  bool col_major;
  bool store;
};

template <typename Frag, typename E>
void move_complete(sgn_sim::WarpCall** lanes, unsigned int) {
  const int warp_base = (int)(sgn_sim::linear_thread() & ~31u);
  for (int l = 0; l < 32; ++l) {
    auto* op = static_cast<MoveOp<Frag, E>*>(lanes[l]->data);
    for (int e = 0; e < Frag::num_elements; ++e) {
      const int f = l * Frag::num_elements + e, r = f / Frag::cols, c = f % Frag::cols;
      const long long i = op->col_major ? (long long)c * op->ldm + r : (long long)r * op->ldm + c;
      if (op->store)
        op->mem.write(i, static_cast<E>(op->frag->x[e]), warp_base + l);
      else
        op->frag->x[e] = static_cast<typename Frag::element_type>(op->mem.read(i, warp_base + l));
    }
  }
}

template <typename Frag, typename E>
void move(const char* what, Frag& frag, Mem<E> m, unsigned int ldm, bool col_major, bool store, const char* file,
          int line) {
  static_assert(std::is_same_v<E, typename Frag::element_type>, "the tile's memory must hold the fragment's element type");
  if (reinterpret_cast<uintptr_t>(m.address()) % 32 != 0)
    sgn_sim::fail(std::string("wmma::") + what + ": the tile's address is not 256-bit aligned (thread " +
                  std::to_string(sgn_sim::linear_thread()) + ")");
  if ((ldm * sizeof(E)) % 16 != 0)
    sgn_sim::fail(std::string("wmma::") + what + ": ldm " + std::to_string(ldm) + " is not a multiple of 16 bytes");
  MoveOp<Frag, E> op{&frag, m, ldm, col_major, store};
  sgn_sim::WarpCall c;
  c.what = what, c.mask = 0xffffffffu, c.complete = &move_complete<Frag, E>, c.data = &op;
  c.key = m.address(), c.key2 = (long long)ldm * 2 + col_major, c.file = file, c.line = line;
  sgn_sim::warp_call(c);
}

inline float tensor_core_input(float v, bool tf32) {
  if (!tf32) return v;
  uint32_t u;
  std::memcpy(&u, &v, 4);
  u &= 0xffffe000u;
  std::memcpy(&v, &u, 4);
  return v;
}

template <typename D, typename A, typename B>
struct MmaOp {
  D* d;
  const A* a;
  const B* b;
  const D* c;
};

template <typename D, typename A, typename B>
void mma_complete(sgn_sim::WarpCall** lanes, unsigned int) {
  constexpr int M = A::rows, K = A::cols, N = B::cols;
  constexpr bool tf32 = std::is_same_v<typename A::element_type, float>;
  float a[M][K], b[K][N], acc[M][N];
  for (int l = 0; l < 32; ++l) {
    auto* op = static_cast<MmaOp<D, A, B>*>(lanes[l]->data);
    for (int e = 0; e < A::num_elements; ++e) {
      const int f = l * A::num_elements + e;
      a[f / K][f % K] = tensor_core_input(static_cast<float>(op->a->x[e]), tf32);
    }
    for (int e = 0; e < B::num_elements; ++e) {
      const int f = l * B::num_elements + e;
      b[f / N][f % N] = tensor_core_input(static_cast<float>(op->b->x[e]), tf32);
    }
    for (int e = 0; e < D::num_elements; ++e) {
      const int f = l * D::num_elements + e;
      acc[f / N][f % N] = op->c->x[e];
    }
  }
  for (int r = 0; r < M; ++r)
    for (int c = 0; c < N; ++c) {
      float s = acc[r][c];
      for (int k = 0; k < K; ++k) s += a[r][k] * b[k][c];
      acc[r][c] = s;
    }
  for (int l = 0; l < 32; ++l) {
    auto* op = static_cast<MmaOp<D, A, B>*>(lanes[l]->data);
    for (int e = 0; e < D::num_elements; ++e) {
      const int f = l * D::num_elements + e;
      op->d->x[e] = acc[f / N][f % N];
    }
  }
}

}  // namespace detail

template <typename Use, int M, int N, int K, typename T, typename Layout, typename P>
void load_matrix_sync(fragment<Use, M, N, K, T, Layout>& a, P ptr, unsigned int ldm,
                      const char* file = __builtin_FILE(), int line = __builtin_LINE()) {
  static_assert(!std::is_same_v<Use, accumulator>, "an accumulator load takes a layout_t");
  detail::move("load_matrix_sync", a, detail::mem(ptr), ldm, std::is_same_v<Layout, col_major>, false, file, line);
}

template <int M, int N, int K, typename P>
void load_matrix_sync(fragment<accumulator, M, N, K, float>& a, P ptr, unsigned int ldm, layout_t layout,
                      const char* file = __builtin_FILE(), int line = __builtin_LINE()) {
  detail::move("load_matrix_sync", a, detail::mem(ptr), ldm, layout == mem_col_major, false, file, line);
}

template <int M, int N, int K, typename P>
void store_matrix_sync(P ptr, const fragment<accumulator, M, N, K, float>& a, unsigned int ldm, layout_t layout,
                       const char* file = __builtin_FILE(), int line = __builtin_LINE()) {
  detail::move("store_matrix_sync", const_cast<fragment<accumulator, M, N, K, float>&>(a), detail::mem(ptr), ldm,
               layout == mem_col_major, true, file, line);
}

template <int M, int N, int K, typename T, typename LA, typename LB>
void mma_sync(fragment<accumulator, M, N, K, float>& d, const fragment<matrix_a, M, N, K, T, LA>& a,
              const fragment<matrix_b, M, N, K, T, LB>& b, const fragment<accumulator, M, N, K, float>& c,
              const char* file = __builtin_FILE(), int line = __builtin_LINE()) {
  using D = fragment<accumulator, M, N, K, float>;
  using A = fragment<matrix_a, M, N, K, T, LA>;
  using B = fragment<matrix_b, M, N, K, T, LB>;
  detail::MmaOp<D, A, B> op{&d, &a, &b, &c};
  sgn_sim::WarpCall call;
  call.what = "mma_sync", call.mask = 0xffffffffu, call.complete = &detail::mma_complete<D, A, B>, call.data = &op;
  call.file = file, call.line = line;
  sgn_sim::warp_call(call);
}

}  // namespace nvcuda::wmma
