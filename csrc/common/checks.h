// Device-neutral argument checks at the op boundary. Whoever dispatches picks the device;
// the checks here only say what the tensor must look like, naming the argument.
#pragma once

#include <ATen/ATen.h>

#define SGN_CHECK_DTYPE(t, dt, name) \
  TORCH_CHECK((t).scalar_type() == (dt), "sgn: ", name, " must be ", (dt), ", got ", (t).scalar_type())
#define SGN_CHECK_CONTIG(t, name) TORCH_CHECK((t).is_contiguous(), "sgn: ", name, " must be contiguous")
#define SGN_CHECK_DIM(t, d, name) \
  TORCH_CHECK((t).dim() == (d), "sgn: ", name, " must have ", d, " dims, got shape ", (t).sizes())
// The dispatcher routes by the highest-priority device among the arguments: a CPU tensor
// next to a CUDA one reaches the CUDA kernel, which must refuse it.
#define SGN_CHECK_SAME_DEVICE(a, b, name_a, name_b)                                                  \
  TORCH_CHECK((a).device() == (b).device(), "sgn: ", name_a, " is on ", (a).device(), " but ", name_b, \
              " on ", (b).device())
