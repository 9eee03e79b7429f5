// Grid keys and kernel offsets, shared by the CPU and CUDA kernels.
#pragma once

#include <ATen/ATen.h>

#include <cstdint>
#include <vector>

#include "common/hd.h"

namespace sgn {

// (b, x, y, z) -> ((b*X + x)*Y + y)*Z + z: an int64 key whose order is lexicographic.
// A plain struct so that device code can take it by value; make_grid validates it.
struct Grid {
  int64_t B, X, Y, Z;
  SGN_HD bool inside(int64_t x, int64_t y, int64_t z) const {
    return x >= 0 && x < X && y >= 0 && y < Y && z >= 0 && z < Z;
  }
  SGN_HD int64_t key(int64_t b, int64_t x, int64_t y, int64_t z) const { return ((b * X + x) * Y + y) * Z + z; }
  SGN_HD void decode(int64_t k, int32_t* out) const {
    out[3] = (int32_t)(k % Z); k /= Z;
    out[2] = (int32_t)(k % Y); k /= Y;
    out[1] = (int32_t)(k % X); out[0] = (int32_t)(k / X);
  }
  SGN_HD int64_t num_keys() const { return B * X * Y * Z; }
};

// The host-side factory: positive sizes whose key range fits in int64.
inline Grid make_grid(int64_t batch_size, at::IntArrayRef shape) {
  TORCH_CHECK(shape.size() == 3, "sgn: spatial_shape must have 3 entries, got ", shape.size());
  Grid g{batch_size, shape[0], shape[1], shape[2]};
  TORCH_CHECK(g.B > 0 && g.X > 0 && g.Y > 0 && g.Z > 0, "sgn: batch_size and spatial_shape must be positive");
  // B*X*Y*Z < 2^62, checked without overflowing
  long double total = (long double)g.B * g.X * g.Y * g.Z;
  TORCH_CHECK(total < 4.611686018427388e18L, "sgn: grid too large for int64 coordinate keys: batch_size ", g.B,
              " x spatial_shape (", g.X, ", ", g.Y, ", ", g.Z, ")");
  return g;
}

// A kernel's shape and dilation by value, for device code: offset k (weight order, x slowest,
// z fastest) is ((i - c0) * d0, (j - c1) * d1, (l - c2) * d2), centred (c = k / 2) or not (c = 0).
struct Kernel {
  int64_t ks[3], dil[3];
  bool centred;
  SGN_HD int64_t volume() const { return ks[0] * ks[1] * ks[2]; }
  SGN_HD void offset(int64_t k, int64_t* o) const {
    const int64_t idx[3] = {k / (ks[1] * ks[2]), (k / ks[2]) % ks[1], k % ks[2]};
    for (int d = 0; d < 3; ++d) o[d] = (idx[d] - (centred ? ks[d] / 2 : 0)) * dil[d];
  }
};

inline Kernel make_kernel(at::IntArrayRef ks, at::IntArrayRef dil, bool centred) {
  TORCH_CHECK(ks.size() == 3 && dil.size() == 3, "sgn: kernel_size and dilation must have 3 entries");
  return Kernel{{ks[0], ks[1], ks[2]}, {dil[0], dil[1], dil[2]}, centred};
}

// All offsets of a kernel, flattened [K * 3] (host code walks them in order).
inline std::vector<int64_t> kernel_offsets(const Kernel& kn) {
  std::vector<int64_t> off(3 * kn.volume());
  for (int64_t k = 0; k < kn.volume(); ++k) kn.offset(k, off.data() + 3 * k);
  return off;
}

}  // namespace sgn
