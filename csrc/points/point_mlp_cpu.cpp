// point_mlp_voxelize on the CPU: one pass over the points for their voxels, the voxels as the
// set bits of a bitmap over the grid (sorted, numbered by rank, as unique_coords numbers them),
// the points grouped by voxel with a stable counting sort, then each voxel on its own (in
// parallel): the mean of its points, and per point, in point order, the 9 features, the Linear,
// the LayerNorm and the ReLU, summed. Deterministic: every sum has one order whatever the
// threads; the voxels and the voxel means are the op-by-op form's bit for bit (the same float32
// operations in the same order), the MLP's sums are in their own order (float rounding apart
// from torch's addmm and layer_norm).
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "common/bitmap_cpu.h"
#include "common/cpu_isa.h"
#include "common/grid.h"
#include "common/vec_cpu.h"
#include "hash/hash_table.h"
#include "points/point_mlp.h"

namespace sgn {

namespace {

constexpr int64_t kNoVoxel = -1;

// The point MLP's parameters: the Linear's weight as [9, C], its bias, the LayerNorm's.
struct VoxelMlp {
  const float* wt;
  const float* bias;
  const float* nw;
  const float* nb;
  int64_t C;
  float eps;
};

// out [C] = the mean over the voxel's n points (rows order[0 .. n) of pts) of
// relu(LayerNorm(bias + [p, p - centre, p - corner] @ wt)), summed in point order.
using voxel_fn = void (*)(const VoxelMlp&, const float*, const int64_t*, int64_t, const float*, const float*,
                          float*, float*);

inline __attribute__((always_inline)) void features(const float* p, const float* centre, const float* corner,
                                                    float* f) {
  for (int d = 0; d < 3; ++d) f[d] = p[d], f[3 + d] = p[d] - centre[d], f[6 + d] = p[d] - corner[d];
}

// Any C: scalar loops (scratch: 2C floats).
void voxel_mlp_any(const VoxelMlp& m, const float* pts, const int64_t* order, int64_t n, const float* centre,
                   const float* corner, float* scratch, float* out) {
  const int64_t C = m.C;
  float* h = scratch;
  float* acc = scratch + C;
  const float inv_c = 1.0f / (float)C;
  for (int64_t q = 0; q < n; ++q) {
    float f[9];
    features(pts + 3 * order[q], centre, corner, f);
    float mean = 0.f;
    for (int64_t c = 0; c < C; ++c) {
      float s = f[0] * m.wt[c];
      for (int j = 1; j < 9; ++j) s += f[j] * m.wt[j * C + c];
      h[c] = m.bias[c] + s;
      mean += h[c];
    }
    mean *= inv_c;
    float var = 0.f;
    for (int64_t c = 0; c < C; ++c) var += (h[c] - mean) * (h[c] - mean);
    const float rstd = 1.0f / std::sqrt(var * inv_c + m.eps);
    for (int64_t c = 0; c < C; ++c) {
      const float y = std::max((h[c] - mean) * rstd * m.nw[c] + m.nb[c], 0.f);
      acc[c] = q == 0 ? y : acc[c] + y;
    }
  }
  for (int64_t c = 0; c < C; ++c) out[c] = acc[c] / (float)n;
}

// C = NV * W (16 on SGN): the channels in NV vectors of W floats, the LayerNorm's sums over
// them as a tree.
template <int W, int NV>
inline __attribute__((always_inline)) void voxel_mlp_vec(const VoxelMlp& m, const float* pts, const int64_t* order,
                                                         int64_t n, const float* centre, const float* corner,
                                                         float* out) {
  using V = typename VecOf<W>::type;
  constexpr int C = NV * W;
  V wt[9][NV], bias[NV], nw[NV], nb[NV], acc[NV];
  for (int j = 0; j < 9; ++j)
    for (int v = 0; v < NV; ++v) wt[j][v] = loadv<W>(m.wt + j * C + W * v);
  for (int v = 0; v < NV; ++v) {
    bias[v] = loadv<W>(m.bias + W * v), nw[v] = loadv<W>(m.nw + W * v), nb[v] = loadv<W>(m.nb + W * v);
    acc[v] = V{};
  }
  auto hsum = [](const V* x) {
    float t[C];
    for (int v = 0; v < NV; ++v) storev<W>(t + W * v, x[v]);
    for (int w = C / 2; w > 0; w /= 2)
      for (int i = 0; i < w; ++i) t[i] += t[i + w];
    return t[0];
  };
  const float inv_c = 1.0f / (float)C;
  for (int64_t q = 0; q < n; ++q) {
    float f[9];
    features(pts + 3 * order[q], centre, corner, f);
    V h[NV];
    for (int v = 0; v < NV; ++v) {
      V s = f[0] * wt[0][v];
      for (int j = 1; j < 9; ++j) s += f[j] * wt[j][v];
      h[v] = bias[v] + s;
    }
    const float mean = hsum(h) * inv_c;
    V d2[NV];
    for (int v = 0; v < NV; ++v) h[v] -= mean, d2[v] = h[v] * h[v];
    const float rstd = 1.0f / std::sqrt(hsum(d2) * inv_c + m.eps);
    for (int v = 0; v < NV; ++v) {
      V y = h[v] * rstd * nw[v] + nb[v];
      y = y > V{} ? y : V{};
      acc[v] += y;
    }
  }
  for (int v = 0; v < NV; ++v) storev<W>(out + W * v, acc[v] / (float)n);
}

__attribute__((target("avx512f,avx512vl,avx2,fma"))) void voxel_mlp_avx512(
    const VoxelMlp& m, const float* pts, const int64_t* order, int64_t n, const float* centre, const float* corner,
    float*, float* out) {
  voxel_mlp_vec<16, 1>(m, pts, order, n, centre, corner, out);
}
__attribute__((target("avx2,fma"))) void voxel_mlp_avx2(const VoxelMlp& m, const float* pts, const int64_t* order,
                                                          int64_t n, const float* centre, const float* corner,
                                                          float*, float* out) {
  voxel_mlp_vec<8, 2>(m, pts, order, n, centre, corner, out);
}

voxel_fn pick_voxel_fn(int64_t C) {
  static const bool has512 = cpu_avx512();
  static const bool has2 = cpu_avx2();
  if (C == 16 && has512) return voxel_mlp_avx512;
  if (C == 16 && has2) return voxel_mlp_avx2;
  return voxel_mlp_any;
}

}  // namespace

std::tuple<at::Tensor, at::Tensor> point_mlp_voxelize_cpu(const at::Tensor& points, const at::Tensor& points_batch,
                                                          const at::Tensor& lower, const at::Tensor& upper,
                                                          at::IntArrayRef grid_size, int64_t batch_size,
                                                          double voxel_size, double box_eps, const at::Tensor& weight,
                                                          const at::Tensor& bias, const at::Tensor& norm_weight,
                                                          const at::Tensor& norm_bias, double eps) {
  check_point_mlp_args(points, points_batch, lower, upper, grid_size, batch_size, weight, bias, norm_weight,
                       norm_bias);
  const Grid g = make_grid(batch_size, grid_size);
  const int64_t P = points.size(0), C = weight.size(0);
  const float* pts = points.data_ptr<float>();
  const int64_t* pb = points_batch.data_ptr<int64_t>();
  const float* lo = lower.data_ptr<float>();
  const float* hi = upper.data_ptr<float>();
  const float dims[3] = {(float)g.X, (float)g.Y, (float)g.Z};
  const int64_t top[3] = {g.X - 1, g.Y - 1, g.Z - 1};
  // the op-by-op form's float32 values: lower + eps, upper - eps, upper - lower, the voxel size
  float lo_in[3], hi_in[3], range[3];
  for (int d = 0; d < 3; ++d) {
    lo_in[d] = lo[d] + (float)box_eps;
    hi_in[d] = hi[d] - (float)box_eps;
    range[d] = hi[d] - lo[d];
  }
  const float vs = (float)voxel_size;

  // 1. each point's voxel key (kNoVoxel outside the box)
  std::vector<int64_t> key(P);
  int64_t bad_batch = at::parallel_reduce(
      0, P, 8192, P,
      [&](int64_t a, int64_t b, int64_t found) {
        for (int64_t i = a; i < b; ++i) {
          const float* p = pts + 3 * i;
          bool in = true;
          for (int d = 0; d < 3; ++d) in = in && p[d] > lo_in[d] && p[d] < hi_in[d];
          if (!in) {
            key[i] = kNoVoxel;
            continue;
          }
          int64_t ix[3];
          for (int d = 0; d < 3; ++d) {
            const float t = dims[d] * (p[d] - lo[d]);  // (two roundings, as torch: no contraction)
            const float q = t / range[d];
            ix[d] = std::min<int64_t>(std::max<int64_t>((int64_t)std::floor(q), 0), top[d]);
          }
          const int64_t bi = pb[i];
          if (bi < 0 || bi >= g.B) {
            found = std::min(found, i);
            key[i] = kNoVoxel;
            continue;
          }
          key[i] = g.key(bi, ix[0], ix[1], ix[2]);
        }
        return found;
      },
      [](int64_t u, int64_t v) { return std::min(u, v); });
  TORCH_CHECK(bad_batch == P, "sgn: points_batch[", bad_batch, "] = ", bad_batch < P ? pb[bad_batch] : 0,
              " is outside [0, batch_size = ", g.B, ")");

  // 2. the voxels, sorted by key, and each point's voxel row
  const int64_t n_keys = g.num_keys(), n_words = (n_keys + 63) / 64;
  std::vector<int64_t> voxel(P);
  std::vector<int64_t> vkeys;  // the sorted keys (the bitmap path decodes its bits instead)
  std::vector<uint64_t> bits;
  std::vector<int64_t> rank;
  int64_t n_vox = 0;
  if (n_words <= std::max<int64_t>(1 << 16, P)) {
    bits.assign(n_words, 0);
    uint64_t* bw = bits.data();
    for (int64_t i = 0; i < P; ++i)  // (one pass of ORs into a bitmap in cache: cheaper than atomics)
      if (key[i] >= 0) bw[key[i] >> 6] |= uint64_t(1) << (key[i] & 63);
    n_vox = bitmap_ranks(bw, n_words, rank);
    at::parallel_for(0, P, 8192, [&](int64_t a, int64_t b) {
      for (int64_t i = a; i < b; ++i) {
        const int64_t k = key[i];
        voxel[i] = k < 0 ? kNoVoxel : bitmap_rank(bw, rank.data(), k);
      }
    });
  } else {
    vkeys = sorted_unique(key.data(), P, n_keys);
    n_vox = (int64_t)vkeys.size();
    at::parallel_for(0, P, 8192, [&](int64_t a, int64_t b) {
      for (int64_t i = a; i < b; ++i)
        voxel[i] = key[i] < 0 ? kNoVoxel : std::lower_bound(vkeys.begin(), vkeys.end(), key[i]) - vkeys.begin();
    });
  }
  auto coords = at::empty({n_vox, 4}, at::kInt);
  auto out = at::empty({n_vox, C}, points.options());
  if (n_vox == 0) return {coords, out};
  int32_t* oc = coords.data_ptr<int32_t>();
  if (!bits.empty()) {
    bitmap_for_each(bits.data(), rank.data(), n_words, [&](int64_t key, int64_t r) { g.decode(key, oc + 4 * r); });
  } else {
    at::parallel_for(0, n_vox, 4096, [&](int64_t a, int64_t b) {
      for (int64_t q = a; q < b; ++q) g.decode(vkeys[q], oc + 4 * q);
    });
  }

  // 3. the points of each voxel, in point order (a stable counting sort)
  std::vector<int64_t> start(n_vox + 1, 0);
  for (int64_t i = 0; i < P; ++i)
    if (voxel[i] >= 0) ++start[voxel[i] + 1];
  for (int64_t v = 0; v < n_vox; ++v) start[v + 1] += start[v];
  std::vector<int64_t> order(start[n_vox]);
  {
    std::vector<int64_t> fill(start.begin(), start.end() - 1);
    for (int64_t i = 0; i < P; ++i)
      if (voxel[i] >= 0) order[fill[voxel[i]]++] = i;
  }

  // 4. per voxel: the mean of its points, then the MLP of each point, summed in point order
  const float* W = weight.data_ptr<float>();
  const float* Bs = bias.data_ptr<float>();
  const float* nw = norm_weight.data_ptr<float>();
  const float* nb = norm_bias.data_ptr<float>();
  float* o = out.data_ptr<float>();
  std::vector<float> wt(9 * C);  // the Linear's weight as [9, C]
  for (int64_t c = 0; c < C; ++c)
    for (int j = 0; j < 9; ++j) wt[j * C + c] = W[c * 9 + j];
  const VoxelMlp mlp{wt.data(), Bs, nw, nb, C, (float)eps};
  const voxel_fn run = pick_voxel_fn(C);
  at::parallel_for(0, n_vox, 256, [&](int64_t a, int64_t b) {
    std::vector<float> scratch(2 * C);
    for (int64_t v = a; v < b; ++v) {
      const int64_t p0 = start[v], p1 = start[v + 1];
      const int64_t cnt = p1 - p0;
      float centre[3], corner[3];
      const float* first = pts + 3 * order[p0];
      for (int d = 0; d < 3; ++d) centre[d] = first[d];
      for (int64_t q = p0 + 1; q < p1; ++q)
        for (int d = 0; d < 3; ++d) centre[d] += pts[3 * order[q] + d];
      for (int d = 0; d < 3; ++d) centre[d] /= (float)cnt;
      const int32_t* vc = oc + 4 * v;
      for (int d = 0; d < 3; ++d) corner[d] = lo[d] + (float)vc[1 + d] * vs;
      run(mlp, pts, order.data() + p0, cnt, centre, corner, scratch.data(), o + v * C);
    }
  });
  return {coords, out};
}

}  // namespace sgn

TORCH_LIBRARY_IMPL(sgn, CPU, m) { m.impl("point_mlp_voxelize", &sgn::point_mlp_voxelize_cpu); }
