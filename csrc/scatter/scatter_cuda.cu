// Scatter reductions on the GPU with the reducers of reducer.h: rows are grouped by slot with
// a stable sort of the index (torch's), then one thread reduces one (slot, channel) over
// its rows in ascending order. Deterministic, no float atomics, the first row wins ties.
#include <ATen/OpMathType.h>
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include "common/cuda_launch.cuh"
#include "scatter/reducer.h"
#include "scatter/scatter.h"

namespace sgn {

namespace {

__global__ void count_kernel(const int64_t* index, unsigned long long* out, int64_t n, int64_t dim_size) {
  SGN_CUDA_LOOP(i, n) {
    const int64_t m = index[i];
    if (m >= 0 && m < dim_size) atomicAdd(&out[m], 1ULL);  // in range (checked on the host); exact in any order
  }
}

template <template <typename, typename> class Reducer, typename scalar_t, typename Write>
__global__ void reduce_kernel(const int64_t* ptr, const int64_t* rows, const scalar_t* src, int64_t c,
                              int64_t dim_size, Write write) {
  SGN_CUDA_LOOP(e, dim_size * c) {
    Reducer<scalar_t, at::opmath_type<scalar_t>> r;
    reduce_slot(r, ptr, rows, src, c, e / c, e % c);
    write(e, r);
  }
}

// The index range, checked before any kernel runs: one sync for the extremes; an entry outside
// is named by the CPU's check. (A device-side assert instead would poison the CUDA context.)
void check_index_range_cuda(const at::Tensor& index, int64_t dim_size) {
  if (index.numel() == 0) return;
  const auto ext = at::stack({index.min(), index.max()}).cpu();
  const int64_t* e = ext.data_ptr<int64_t>();
  if (e[0] < 0 || e[1] >= dim_size) {
    check_index_range(index.cpu(), dim_size);
    TORCH_CHECK(false, "sgn: index out of range");
  }
}

struct Groups {
  at::Tensor ptr, rows;  // int64 [M + 1], [N]: rows of slot m at ptr[m] .. ptr[m + 1], ascending
};

Groups group_rows(const at::Tensor& index, int64_t dim_size) {
  auto counts = at::zeros({dim_size}, index.options());
  SGN_LAUNCH(count_kernel, index.numel(), index.data_ptr<int64_t>(),
             reinterpret_cast<unsigned long long*>(counts.data_ptr<int64_t>()), index.numel(), dim_size);
  auto ptr = at::zeros({dim_size + 1}, index.options());
  ptr.narrow(0, 1, dim_size).copy_(counts.cumsum(0));
  // 32-bit keys when the slots fit: the same stable order in half the radix passes of 64-bit keys
  // (the sort is most of a scatter's time on a GPU: benchmarks/gpu_model.py)
  const at::Tensor keys = dim_size <= INT32_MAX ? index.to(at::kInt) : index;
  return {ptr, std::get<1>(keys.sort(/*stable=*/true, 0, false))};
}

template <typename scalar_t>
struct SumOut {
  scalar_t* out;
  template <typename R>
  __device__ void operator()(int64_t e, const R& r) const { out[e] = r.value(); }
};

template <typename scalar_t>
struct MaxOut {
  scalar_t* out;
  int64_t* arg;
  int64_t n;  // the argmax of an empty slot
  template <typename R>
  __device__ void operator()(int64_t e, const R& r) const { out[e] = r.value(); arg[e] = r.argmax(n); }
};

}  // namespace

at::Tensor scatter_count_cuda(const at::Tensor& index, int64_t dim_size) {
  check_scatter_index(index, dim_size);
  const c10::cuda::CUDAGuard guard(index.device());
  check_index_range_cuda(index, dim_size);
  auto out = at::zeros({dim_size}, index.options());
  SGN_LAUNCH(count_kernel, index.numel(), index.data_ptr<int64_t>(),
             reinterpret_cast<unsigned long long*>(out.data_ptr<int64_t>()), index.numel(), dim_size);
  return out;
}

at::Tensor scatter_sum_cuda(const at::Tensor& src, const at::Tensor& index, int64_t dim_size) {
  check_scatter_args(src, index, dim_size);
  const c10::cuda::CUDAGuard guard(src.device());
  check_index_range_cuda(index, dim_size);
  const int64_t n = src.size(0), c = src.size(1);
  auto out = at::zeros({dim_size, c}, src.options());
  if (n == 0 || dim_size == 0 || c == 0) return out;
  const Groups g = group_rows(index, dim_size);
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, src.scalar_type(), "sgn_scatter_sum_cuda", [&] {
    SGN_LAUNCH((reduce_kernel<SumReducer, scalar_t, SumOut<scalar_t>>), dim_size * c, g.ptr.data_ptr<int64_t>(),
               g.rows.data_ptr<int64_t>(), src.data_ptr<scalar_t>(), c, dim_size,
               SumOut<scalar_t>{out.data_ptr<scalar_t>()});
  });
  return out;
}

std::tuple<at::Tensor, at::Tensor> scatter_max_cuda(const at::Tensor& src, const at::Tensor& index,
                                                    int64_t dim_size) {
  check_scatter_args(src, index, dim_size);
  const c10::cuda::CUDAGuard guard(src.device());
  check_index_range_cuda(index, dim_size);
  const int64_t n = src.size(0), c = src.size(1);
  auto out = at::zeros({dim_size, c}, src.options());
  auto arg = at::full({dim_size, c}, n, index.options());
  if (n == 0 || dim_size == 0 || c == 0) return {out, arg};
  const Groups g = group_rows(index, dim_size);
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, src.scalar_type(), "sgn_scatter_max_cuda", [&] {
    SGN_LAUNCH((reduce_kernel<MaxReducer, scalar_t, MaxOut<scalar_t>>), dim_size * c, g.ptr.data_ptr<int64_t>(),
               g.rows.data_ptr<int64_t>(), src.data_ptr<scalar_t>(), c, dim_size,
               MaxOut<scalar_t>{out.data_ptr<scalar_t>(), arg.data_ptr<int64_t>(), n});
  });
  return {out, arg};
}

}  // namespace sgn

TORCH_LIBRARY_IMPL(sgn, CUDA, m) {
  m.impl("scatter_sum", &sgn::scatter_sum_cuda);
  m.impl("scatter_count", &sgn::scatter_count_cuda);
  m.impl("scatter_max", &sgn::scatter_max_cuda);
}
