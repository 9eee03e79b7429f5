// Kernels that test the block-level simulation itself (test_block.py): barriers, shared memory
// and its race check, the warp intrinsics and WMMA, each with a correct and a broken variant.
// Registered as torch.ops.sgn_sim_rt.block_* beside the runtime's controls.
#include <ATen/ATen.h>
#include <torch/library.h>

#include <mma.h>

#include <c10/cuda/CUDAException.h>

#include "common/cuda_block.cuh"

namespace {

using sgn::smem_ptr;

// Sum of each block's slice of x by a tree in shared memory.
//   variant 0: correct; 1: no barrier after the stores; 2: no barrier inside the tree;
//   3: a barrier only some threads reach; 4: a thread returns before the barrier;
//   5: two different barriers; 6: the barrier in a loop whose trip count differs by thread
__global__ void block_sum_kernel(const float* x, float* out, int64_t n, int variant) {
  SGN_SHARED_ARRAY(float, s, 256);
  const int t = (int)threadIdx.x, nt = (int)blockDim.x;
  const int64_t i = (int64_t)blockIdx.x * nt + t;
  if (variant == 4 && t == 5) return;
  s[t] = i < n ? x[i] : 0.0f;
  if (variant == 3) {
    if (t < nt / 2) __syncthreads();
  } else if (variant == 5) {
    if (t % 2)
      __syncthreads();
    else
      __syncthreads();
  } else if (variant == 6) {
    for (int r = 0; r < 1 + (t == 7); ++r) __syncthreads();
  } else if (variant != 1) {
    __syncthreads();
  }
  for (int h = nt / 2; h > 0; h /= 2) {
    if (t < h) {
      const float a = s[t], b = s[t + h];
      s[t] = a + b;
    }
    if (variant != 2) __syncthreads();
  }
  if (t == 0) out[blockIdx.x] = s[0];
}

at::Tensor block_sum(const at::Tensor& x, int64_t threads, int64_t variant) {
  TORCH_CHECK(threads >= 1 && threads <= 256 && (threads & (threads - 1)) == 0, "threads: a power of two up to 256");
  const int64_t n = x.numel(), blocks = std::max<int64_t>(1, (n + threads - 1) / threads);
  auto out = at::zeros({blocks}, x.options());
  SGN_KERNEL_CALL(block_sum_kernel, dim3((unsigned int)blocks), dim3((unsigned int)threads), 0, nullptr,
                  x.data_ptr<float>(), out.data_ptr<float>(), n, (int)variant);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  return out;
}

// Each thread's results of the warp intrinsics, [threads, 12]: with a full mask, shfl from lane
// (l * 7 + 3) % 32, up 3, down 5, xor 6; the same four within groups of `width`; ballot / any /
// all of (l % 3 == 0), (l == 4), (l < 40); the barrier counts (count, and, or). mask: the lanes
// that take part (all others skip the calls).
__global__ void warp_ops_kernel(int32_t* out, unsigned int mask, int width) {
  const int t = (int)threadIdx.x, lane = t % 32;
  int32_t* o = out + (int64_t)t * 12;
  const int v = 1000 + t;
  if (mask >> lane & 1) {
    if (mask == 0xffffffffu) {
      o[0] = __shfl_sync(mask, v, (lane * 7 + 3) % 32);
      o[1] = __shfl_up_sync(mask, v, 3);
      o[2] = __shfl_down_sync(mask, v, 5);
      o[3] = __shfl_xor_sync(mask, v, 6);
    }
    o[4] = __shfl_sync(mask, v, (lane * 7 + 3) % width, width);
    o[5] = __shfl_up_sync(mask, v, 3, width);
    o[6] = __shfl_down_sync(mask, v, 5, width);
    o[7] = __shfl_xor_sync(mask, v, 6, width);
    o[8] = (int32_t)__ballot_sync(mask, lane % 3 == 0);
    o[9] = __any_sync(mask, lane == 4) * 2 + __all_sync(mask, lane < 40);
  }
  o[10] = __syncthreads_count(t % 4 == 0);
  o[11] = __syncthreads_and(t < 1000) * 2 + __syncthreads_or(t == 0);
}

at::Tensor warp_ops(int64_t threads, int64_t mask, int64_t width) {
  auto out = at::full({threads, 12}, -1, at::kInt);
  SGN_KERNEL_CALL(warp_ops_kernel, dim3(1), dim3((unsigned int)threads), 0, nullptr, out.data_ptr<int32_t>(),
                  (unsigned int)mask, (int)width);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  return out;
}

// Shared memory between lanes of a warp and between warps: thread `writer` stores, thread
// `reader` loads. sync 0: no barrier; 1: __syncwarp(); 2: __syncthreads(); 3: the reader reads
// twice and the writer writes again after one barrier (write after read); 4: the reader reads
// without anyone writing.
__global__ void handoff_kernel(int32_t* out, int writer, int reader, int sync) {
  SGN_SHARED_ARRAY(int32_t, s, 64);
  const int t = (int)threadIdx.x;
  if (sync == 3) {
    if (t == writer) s[0] = 1;
    __syncthreads();
    if (t == reader) out[0] = s[0];
    if (t == writer) s[0] = 2;
    __syncthreads();
    return;
  }
  if (t == writer && sync != 4) s[0] = 42;
  if (sync == 1) __syncwarp();
  if (sync == 2) __syncthreads();
  if (t == reader) out[0] = s[0];
}

int64_t handoff(int64_t threads, int64_t writer, int64_t reader, int64_t sync) {
  auto out = at::full({1}, -1, at::kInt);
  SGN_KERNEL_CALL(handoff_kernel, dim3(1), dim3((unsigned int)threads), 0, nullptr, out.data_ptr<int32_t>(),
                  (int)writer, (int)reader, (int)sync);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  return out.item<int32_t>();
}

// Dynamic shared memory: each thread writes its id at t, reads its neighbour's after a barrier;
// `extra` elements more than the launch gave are touched (0: none).
__global__ void dynamic_kernel(int32_t* out, int extra) {
  SGN_DYNAMIC_SHARED(int32_t, s);
  const int t = (int)threadIdx.x, nt = (int)blockDim.x;
  s[t] = t;
  __syncthreads();
  out[t] = s[(t + 1) % nt];
  if (extra && t == 0) s[nt + extra - 1] = 0;
}

at::Tensor dynamic(int64_t threads, int64_t extra) {
  auto out = at::full({threads}, -1, at::kInt);
  SGN_KERNEL_CALL(dynamic_kernel, dim3(1), dim3((unsigned int)threads), (size_t)threads * 4, nullptr,
                  out.data_ptr<int32_t>(), (int)extra);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  return out;
}

// D = A B + C with WMMA: a [16, K], b [K, 16], c [16, 16] in global memory; through shared memory
// when via_shared (with the barrier between the copy and the loads unless skip_barrier).
template <typename mma_t, typename mem_t, int K>
__global__ void wmma_kernel(const mem_t* a, const mem_t* b, const float* c, float* d, bool a_col, bool b_col,
                            bool via_shared, bool skip_barrier) {
  using namespace nvcuda;
  SGN_SHARED_ARRAY(mem_t, sa, 16 * K);
  SGN_SHARED_ARRAY(mem_t, sb, 16 * K);
  const int t = (int)threadIdx.x;
  if (via_shared) {
    for (int e = t; e < 16 * K; e += 32) sa[e] = a[e], sb[e] = b[e];
    if (!skip_barrier) __syncthreads();
  }
  wmma::fragment<wmma::matrix_a, 16, 16, K, mma_t, wmma::row_major> fa_r;
  wmma::fragment<wmma::matrix_a, 16, 16, K, mma_t, wmma::col_major> fa_c;
  wmma::fragment<wmma::matrix_b, 16, 16, K, mma_t, wmma::row_major> fb_r;
  wmma::fragment<wmma::matrix_b, 16, 16, K, mma_t, wmma::col_major> fb_c;
  wmma::fragment<wmma::accumulator, 16, 16, K, float> acc;
  wmma::load_matrix_sync(acc, c, 16, wmma::mem_row_major);
  const unsigned int lda = a_col ? 16 : K, ldb = b_col ? K : 16;
  if (via_shared) {
    if (a_col) wmma::load_matrix_sync(fa_c, sgn::smem_ptr<const mem_t>(sa), lda); else wmma::load_matrix_sync(fa_r, sgn::smem_ptr<const mem_t>(sa), lda);
    if (b_col) wmma::load_matrix_sync(fb_c, sgn::smem_ptr<const mem_t>(sb), ldb); else wmma::load_matrix_sync(fb_r, sgn::smem_ptr<const mem_t>(sb), ldb);
  } else {
    if (a_col) wmma::load_matrix_sync(fa_c, a, lda); else wmma::load_matrix_sync(fa_r, a, lda);
    if (b_col) wmma::load_matrix_sync(fb_c, b, ldb); else wmma::load_matrix_sync(fb_r, b, ldb);
  }
  if (std::is_same_v<mma_t, wmma::precision::tf32>) {
    for (int e = 0; e < fa_r.num_elements; ++e) fa_r.x[e] = wmma::__float_to_tf32(fa_r.x[e]), fa_c.x[e] = wmma::__float_to_tf32(fa_c.x[e]);
    for (int e = 0; e < fb_r.num_elements; ++e) fb_r.x[e] = wmma::__float_to_tf32(fb_r.x[e]), fb_c.x[e] = wmma::__float_to_tf32(fb_c.x[e]);
  }
  if (a_col && b_col) wmma::mma_sync(acc, fa_c, fb_c, acc);
  if (a_col && !b_col) wmma::mma_sync(acc, fa_c, fb_r, acc);
  if (!a_col && b_col) wmma::mma_sync(acc, fa_r, fb_c, acc);
  if (!a_col && !b_col) wmma::mma_sync(acc, fa_r, fb_r, acc);
  wmma::store_matrix_sync(d, acc, 16, wmma::mem_row_major);
}

// kind: "half", "bfloat16", "tf32"; a [16, K] (row-major, or [K, 16] col-major storage when a_col), b likewise.
at::Tensor wmma(const std::string& kind, const at::Tensor& a, const at::Tensor& b, const at::Tensor& c, bool a_col,
                bool b_col, bool via_shared, bool skip_barrier, int64_t threads) {
  auto d = at::zeros({16, 16}, at::kFloat);
  const dim3 grid(1), block((unsigned int)threads);
  if (kind == "half") {
    SGN_KERNEL_CALL((wmma_kernel<__half, __half, 16>), grid, block, 0, nullptr,
                    reinterpret_cast<const __half*>(a.data_ptr<at::Half>()), reinterpret_cast<const __half*>(b.data_ptr<at::Half>()),
                    c.data_ptr<float>(), d.data_ptr<float>(), a_col, b_col, via_shared, skip_barrier);
  } else if (kind == "bfloat16") {
    SGN_KERNEL_CALL((wmma_kernel<__nv_bfloat16, __nv_bfloat16, 16>), grid, block, 0, nullptr,
                    reinterpret_cast<const __nv_bfloat16*>(a.data_ptr<at::BFloat16>()),
                    reinterpret_cast<const __nv_bfloat16*>(b.data_ptr<at::BFloat16>()), c.data_ptr<float>(),
                    d.data_ptr<float>(), a_col, b_col, via_shared, skip_barrier);
  } else {
    TORCH_CHECK(kind == "tf32", "kind: half, bfloat16 or tf32");
    SGN_KERNEL_CALL((wmma_kernel<nvcuda::wmma::precision::tf32, float, 8>), grid, block, 0, nullptr,
                    a.data_ptr<float>(), b.data_ptr<float>(), c.data_ptr<float>(), d.data_ptr<float>(), a_col, b_col,
                    via_shared, skip_barrier);
  }
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  return d;
}

double float_to_tf32(double v) { return nvcuda::wmma::__float_to_tf32((float)v); }

}  // namespace

TORCH_LIBRARY_FRAGMENT(sgn_sim_rt, m) {
  m.def("block_sum(Tensor x, int threads, int variant) -> Tensor", &block_sum);
  m.def("block_warp_ops(int threads, int mask, int width) -> Tensor", &warp_ops);
  m.def("block_handoff(int threads, int writer, int reader, int sync) -> int", &handoff);
  m.def("block_dynamic(int threads, int extra) -> Tensor", &dynamic);
  m.def("block_wmma(str kind, Tensor a, Tensor b, Tensor c, bool a_col, bool b_col, bool via_shared, "
        "bool skip_barrier, int threads) -> Tensor", &wmma);
  m.def("float_to_tf32(float v) -> float", &float_to_tf32);
}
