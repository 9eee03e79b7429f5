// Sparse convolution on the GPU, deterministic by construction: every output element and
// every weight-gradient element is summed by one thread (or one GEMM) in a fixed order; no
// float atomics anywhere, and the input gradient is the forward over the transposed map.
// Which path a conv takes: cuda_conv_path (implicit_gemm.h).
//   implicit GEMM (auto for Cin, Cout >= 8: 16-bit at any size, float32 / 64 from 4096 rows):
//     implicit_gemm_cuda.cu, shared-memory tiles,
//     register-blocked FMA or tensor cores;
//   fused path (narrower convs): one thread per output element (conv_rules.h: fused_output);
//     the weight gradient as partials per fixed chunk of kDeviceGradChunk rows (wgrad_partial),
//     summed in chunk order;
//   GEMM path (1x1x1 submanifold convs, and on request): im2col_gemm.h on cuBLAS, with a gather
//     kernel.
// Accumulation is in float32 for half / bfloat16 / float (float64 for double).
#include <ATen/OpMathType.h>
#include <ATen/Dispatch.h>
#include <torch/library.h>

#include "common/cuda_launch.cuh"
#include "conv/conv.h"
#include "conv/conv_rules.h"
#include "conv/im2col_gemm.h"
#include "conv/implicit_gemm.h"

namespace sgn {

namespace {

template <typename scalar_t>
__global__ void fused_forward_kernel(const scalar_t* x, const scalar_t* w, const scalar_t* bias, const int32_t* nbr,
                                     scalar_t* out, int64_t n_out, int64_t K, int64_t cin, int64_t cout,
                                     bool reverse) {
  using acc_t = at::opmath_type<scalar_t>;
  SGN_CUDA_LOOP(e, n_out * cout) {
    const int64_t i = e / cout, c = e % cout;
    out[e] = static_cast<scalar_t>(fused_output<scalar_t, acc_t>(x, w, bias, nbr, i, c, K, cin, cout, reverse));
  }
}

template <typename scalar_t, typename acc_t>
__global__ void fused_wgrad_partial_kernel(const scalar_t* x, const scalar_t* g, const int32_t* nbr, acc_t* partial,
                                           int64_t n_out, int64_t K, int64_t cin, int64_t cout, int64_t n_chunks) {
  const int64_t wsize = K * cin * cout;
  SGN_CUDA_LOOP(e, n_chunks * wsize) {
    const int64_t ch = e / wsize, q = e % wsize;
    const int64_t k = q / (cin * cout), ci = (q / cout) % cin, c = q % cout;
    const int64_t r0 = ch * kDeviceGradChunk, r1 = r0 + kDeviceGradChunk < n_out ? r0 + kDeviceGradChunk : n_out;
    partial[e] = wgrad_partial<scalar_t, acc_t>(x, g, nbr, r0, r1, k, ci, c, K, cin, cout);
  }
}

template <typename scalar_t, typename acc_t>
__global__ void sum_partials_kernel(const acc_t* partial, scalar_t* gw, int64_t n_chunks, int64_t wsize) {
  SGN_CUDA_LOOP(q, wsize) gw[q] = static_cast<scalar_t>(sum_partials(partial, n_chunks, wsize, q));
}

template <typename scalar_t>
__global__ void gather_kernel(const scalar_t* x, const int32_t* nbr, scalar_t* col, int64_t r0, int64_t rows,
                              int64_t K, int64_t cin, bool reverse) {
  const int64_t width = K * cin;
  SGN_CUDA_LOOP(e, rows * width) col[e] = gathered(x, nbr, r0, e / width, e % width, K, cin, reverse);
}

// Fills col with the gathered inputs of output rows r0 .. r0 + col.size(0).
void gather_cuda(const at::Tensor& x, const at::Tensor& nbr, at::Tensor& col, int64_t r0, bool reverse) {
  const int64_t rows = col.size(0), K = nbr.size(1), cin = x.size(1);
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, x.scalar_type(), "sgn_gather_cuda", [&] {
    SGN_LAUNCH(gather_kernel<scalar_t>, rows * K * cin, x.data_ptr<scalar_t>(), nbr.data_ptr<int32_t>(),
               col.data_ptr<scalar_t>(), r0, rows, K, cin, reverse);
  });
}

void check_cuda_algo(int64_t algo) {
  TORCH_CHECK((algo >= 0 && algo <= 4) || algo == kAlgoImplicitGemm,
              "sgn: conv algo must be 0-4 or 6 (implicit GEMM) on CUDA (5, blocked, is CPU only), got ", algo);
}

CudaConvPath conv_path(const at::Tensor& x, int64_t n_out, int64_t cin, int64_t cout, int64_t K, int64_t centre,
                       int64_t algo) {
  const bool sixteen_bit = x.scalar_type() == at::kHalf || x.scalar_type() == at::kBFloat16;
  return cuda_conv_path(n_out, cin, cout, K, centre, algo, sixteen_bit, sixteen_bit && cuda_tensor_cores());
}

}  // namespace

at::Tensor conv_forward_cuda(const at::Tensor& x, const at::Tensor& weight, const c10::optional<at::Tensor>& bias,
                             const at::Tensor& nbr, int64_t centre, int64_t algo, bool reverse, bool check_map) {
  check_conv_args(x, weight, bias, nbr, centre);
  check_cuda_algo(algo);
  const c10::cuda::CUDAGuard guard(x.device());
  if (check_map) check_map_entries_on_device(nbr, x.size(0), "features have " + std::to_string(x.size(0)) + " rows");
  const int64_t n_out = nbr.size(0), K = nbr.size(1), cin = weight.size(1), cout = weight.size(2);
  at::Tensor b;
  if (bias.has_value() && bias->defined()) b = bias->contiguous();
  const CudaConvPath path = conv_path(x, n_out, cin, cout, K, centre, algo);
  if (path == CudaConvPath::kImplicit) return implicit_conv_forward(x, weight, b, nbr, reverse);
  if (path == CudaConvPath::kGemm)
    return im2col_forward(x, weight, b, n_out, centre, reverse, [&](at::Tensor& col, int64_t r0, bool rev) {
      gather_cuda(x, nbr, col, r0, rev);
    });
  auto out = at::empty({n_out, cout}, x.options());
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, x.scalar_type(), "sgn_conv_forward_cuda", [&] {
    SGN_LAUNCH(fused_forward_kernel<scalar_t>, n_out * cout, x.data_ptr<scalar_t>(), weight.data_ptr<scalar_t>(),
               b.defined() ? b.data_ptr<scalar_t>() : nullptr, nbr.data_ptr<int32_t>(), out.data_ptr<scalar_t>(),
               n_out, K, cin, cout, reverse);
  });
  return out;
}

at::Tensor conv_weight_grad_cuda(const at::Tensor& x, const at::Tensor& grad_out, const at::Tensor& nbr,
                                 int64_t centre, int64_t algo, bool check_map) {
  check_weight_grad_args(x, grad_out, nbr, centre);
  check_cuda_algo(algo);
  const c10::cuda::CUDAGuard guard(x.device());
  if (check_map) check_map_entries_on_device(nbr, x.size(0), "features have " + std::to_string(x.size(0)) + " rows");
  const int64_t n_out = nbr.size(0), K = nbr.size(1), cin = x.size(1), cout = grad_out.size(1);
  const CudaConvPath path = conv_path(x, n_out, cin, cout, K, centre, algo);
  if (path == CudaConvPath::kImplicit) return implicit_conv_weight_grad(x, grad_out, nbr);
  if (path == CudaConvPath::kGemm)
    return im2col_weight_grad(x, grad_out, K, centre, [&](at::Tensor& col, int64_t r0, bool rev) {
      gather_cuda(x, nbr, col, r0, rev);
    });
  auto gw = at::zeros({K, cin, cout}, x.options());
  if (n_out == 0) return gw;
  const int64_t n_chunks = (n_out + kDeviceGradChunk - 1) / kDeviceGradChunk, wsize = K * cin * cout;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, x.scalar_type(), "sgn_conv_weight_grad_cuda", [&] {
    using acc_t = at::opmath_type<scalar_t>;
    auto partial = at::empty({n_chunks * wsize}, x.options().dtype(c10::CppTypeToScalarType<acc_t>::value));
    SGN_LAUNCH((fused_wgrad_partial_kernel<scalar_t, acc_t>), n_chunks * wsize, x.data_ptr<scalar_t>(),
               grad_out.data_ptr<scalar_t>(), nbr.data_ptr<int32_t>(), partial.data_ptr<acc_t>(), n_out, K, cin,
               cout, n_chunks);
    SGN_LAUNCH((sum_partials_kernel<scalar_t, acc_t>), wsize, partial.data_ptr<acc_t>(), gw.data_ptr<scalar_t>(),
               n_chunks, wsize);
  });
  return gw;
}

}  // namespace sgn

TORCH_LIBRARY_IMPL(sgn, CUDA, m) {
  m.impl("conv_forward", &sgn::conv_forward_cuda);
  m.impl("conv_weight_grad", &sgn::conv_weight_grad_cuda);
}
