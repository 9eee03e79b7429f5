// Shared helpers of the sgn extension: argument checks and grid key packing.
#pragma once

#include <ATen/ATen.h>
#include <ATen/Parallel.h>

#include <cstdint>
#include <vector>

namespace sgn {

#define SGN_CHECK_CPU(t, name) \
  TORCH_CHECK((t).device().is_cpu(), "sgn: ", name, " must be a CPU tensor, got ", (t).device())
#define SGN_CHECK_DTYPE(t, dt, name) \
  TORCH_CHECK((t).scalar_type() == (dt), "sgn: ", name, " must be ", (dt), ", got ", (t).scalar_type())
#define SGN_CHECK_CONTIG(t, name) TORCH_CHECK((t).is_contiguous(), "sgn: ", name, " must be contiguous")
#define SGN_CHECK_DIM(t, d, name) \
  TORCH_CHECK((t).dim() == (d), "sgn: ", name, " must have ", d, " dims, got shape ", (t).sizes())

// (b, x, y, z) -> ((b*X + x)*Y + y)*Z + z: an int64 key whose order is lexicographic.
struct Grid {
  int64_t B, X, Y, Z;
  Grid(int64_t b, at::IntArrayRef shape) : B(b), X(shape[0]), Y(shape[1]), Z(shape[2]) {
    TORCH_CHECK(shape.size() == 3, "sgn: spatial_shape must have 3 entries, got ", shape.size());
    TORCH_CHECK(B > 0 && X > 0 && Y > 0 && Z > 0, "sgn: batch_size and spatial_shape must be positive");
    // B*X*Y*Z < 2^62, checked without overflowing
    long double total = (long double)B * X * Y * Z;
    TORCH_CHECK(total < 4.611686018427388e18L, "sgn: grid too large for int64 coordinate keys: batch_size ",
                B, " x spatial_shape (", X, ", ", Y, ", ", Z, ")");
  }
  inline bool inside(int64_t x, int64_t y, int64_t z) const {
    return x >= 0 && x < X && y >= 0 && y < Y && z >= 0 && z < Z;
  }
  inline int64_t key(int64_t b, int64_t x, int64_t y, int64_t z) const { return ((b * X + x) * Y + y) * Z + z; }
  inline void decode(int64_t k, int32_t* out) const {
    out[3] = (int32_t)(k % Z); k /= Z;
    out[2] = (int32_t)(k % Y); k /= Y;
    out[1] = (int32_t)(k % X); out[0] = (int32_t)(k / X);
  }
  int64_t num_keys() const { return B * X * Y * Z; }
};

// Kernel offsets in weight order (x slowest, z fastest), scaled by dilation; centred or k*d.
inline std::vector<int64_t> kernel_offsets(at::IntArrayRef ks, at::IntArrayRef dil, bool centred) {
  TORCH_CHECK(ks.size() == 3 && dil.size() == 3, "sgn: kernel_size and dilation must have 3 entries");
  std::vector<int64_t> off;
  for (int64_t i = 0; i < ks[0]; ++i)
    for (int64_t j = 0; j < ks[1]; ++j)
      for (int64_t l = 0; l < ks[2]; ++l) {
        off.push_back((i - (centred ? ks[0] / 2 : 0)) * dil[0]);
        off.push_back((j - (centred ? ks[1] / 2 : 0)) * dil[1]);
        off.push_back((l - (centred ? ks[2] / 2 : 0)) * dil[2]);
      }
  return off;
}

}  // namespace sgn
