// The fused BatchNorm's argument checks, device-neutral, naming the argument.
#include "norm/batch_norm.h"

namespace sgn {

namespace {

void check_channel_vector(const at::Tensor& x, const at::Tensor& t, const char* name) {
  SGN_CHECK_SAME_DEVICE(x, t, "x", name);
  TORCH_CHECK(t.scalar_type() == x.scalar_type(), "sgn: ", name, " is ", t.scalar_type(), " but x is ",
              x.scalar_type());
  TORCH_CHECK(t.dim() == 1 && t.size(0) == x.size(1), "sgn: ", name, " must be [", x.size(1), "], got ",
              t.sizes());
  SGN_CHECK_CONTIG(t, name);
}

void check_rows(const at::Tensor& x, const char* name) {
  SGN_CHECK_DIM(x, 2, name);
  SGN_CHECK_CONTIG(x, name);
  TORCH_CHECK(x.scalar_type() == at::kFloat || x.scalar_type() == at::kDouble,
              "sgn: batch_norm_relu takes float32 or float64 ", name, ", got ", x.scalar_type());
}

}  // namespace

void check_batch_norm_relu_args(const at::Tensor& x, const c10::optional<at::Tensor>& weight,
                                const c10::optional<at::Tensor>& bias, const c10::optional<at::Tensor>& running_mean,
                                const c10::optional<at::Tensor>& running_var, bool training) {
  check_rows(x, "x (the [N, C] features)");
  TORCH_CHECK(weight.has_value() == bias.has_value(), "sgn: batch_norm_relu takes weight and bias together");
  TORCH_CHECK(running_mean.has_value() == running_var.has_value(),
              "sgn: batch_norm_relu takes running_mean and running_var together");
  TORCH_CHECK(training || running_mean.has_value(),
              "sgn: batch_norm_relu in eval mode needs running_mean and running_var");
  if (weight) check_channel_vector(x, *weight, "weight");
  if (bias) check_channel_vector(x, *bias, "bias");
  if (running_mean) check_channel_vector(x, *running_mean, "running_mean");
  if (running_var) check_channel_vector(x, *running_var, "running_var");
}

void check_batch_norm_relu_backward_args(const at::Tensor& grad, const at::Tensor& x, const at::Tensor& y,
                                         const c10::optional<at::Tensor>& weight, const at::Tensor& mean,
                                         const at::Tensor& invstd) {
  check_rows(x, "x (the [N, C] features)");
  const std::pair<const at::Tensor*, const char*> rows[] = {{&grad, "grad"}, {&y, "y"}};
  for (const auto& [t, name] : rows) {
    check_rows(*t, name);
    SGN_CHECK_SAME_DEVICE(x, *t, "x", name);
    TORCH_CHECK(t->scalar_type() == x.scalar_type(), "sgn: ", name, " is ", t->scalar_type(), " but x is ",
                x.scalar_type());
    TORCH_CHECK(t->sizes() == x.sizes(), "sgn: ", name, " is ", t->sizes(), " but x is ", x.sizes());
  }
  if (weight) check_channel_vector(x, *weight, "weight");
  check_channel_vector(x, mean, "mean");
  check_channel_vector(x, invstd, "invstd");
}

}  // namespace sgn
