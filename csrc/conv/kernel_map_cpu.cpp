// Kernel maps on the CPU: for every output site and kernel offset, the input row it reads.
//   nbr [N_out, K] int32, -1 where the neighbour is inactive; offsets in weight order.
#include <ATen/Parallel.h>
#include <torch/library.h>

#include "common/bitmap_cpu.h"
#include "conv/conv.h"
#include "conv/map_rules.h"
#include "hash/coord_hash.h"

#include <algorithm>
#include <climits>
#include <cstdlib>

namespace sgn {

namespace {

// Packed keys of coords in ascending order, and the coords row of each (empty: already sorted).
// Raises naming the row on a coordinate outside the grid, both rows on a duplicate.
struct SortedCoords {
  std::vector<int64_t> keys, rows;  // keys: n sorted keys, then an INT64_MAX sentinel
  inline int64_t row(int64_t p) const { return rows.empty() ? p : rows[p]; }
};

SortedCoords sort_coords(const at::Tensor& coords, const Grid& g) {
  SortedCoords s;
  check_coords_inside(coords, g);
  s.keys = pack_coords(coords, g);
  const int64_t n = (int64_t)s.keys.size();
  bool sorted = true;
  for (int64_t p = 1; p < n && sorted; ++p) sorted = s.keys[p - 1] < s.keys[p];
  if (!sorted) {
    s.rows.resize(n);
    for (int64_t p = 0; p < n; ++p) s.rows[p] = p;
    radix_sort_pairs(s.keys, s.rows, g.num_keys());  // stable: equal keys keep row order
  }
  for (int64_t p = 1; p < n; ++p)
    if (s.keys[p - 1] == s.keys[p]) {
      const int32_t* c = coords.data_ptr<int32_t>() + 4 * s.row(p);
      TORCH_CHECK(false, "sgn: duplicate coordinate (b, x, y, z) = (", c[0], ", ", c[1], ", ", c[2], ", ", c[3],
                  ") in coords rows ", s.row(p - 1), " and ", s.row(p));
    }
  s.keys.push_back(INT64_MAX);  // sentinel: merge walks need no end check
  return s;
}

}  // namespace

// Neighbours are found by merge-joining the sorted keys with themselves shifted by each
// offset's key delta: a linear, cache-friendly walk instead of one hash probe per pair.
at::Tensor subm_map_cpu(const at::Tensor& coords, at::IntArrayRef spatial_shape, int64_t batch_size,
                        at::IntArrayRef kernel_size, at::IntArrayRef dilation) {
  check_subm_args(coords, kernel_size, dilation);
  const Grid g = make_grid(batch_size, spatial_shape);
  const int64_t n = coords.size(0);
  const std::vector<int64_t> off = kernel_offsets(make_kernel(kernel_size, dilation, true));
  const int64_t K = (int64_t)off.size() / 3, centre = K / 2;
  auto nbr = at::full({n, K}, -1, at::kInt);
  if (n == 0) return nbr;
  const SortedCoords s = sort_coords(coords, g);
  const int64_t* keys = s.keys.data();
  const int32_t* c = coords.data_ptr<int32_t>();
  int32_t* m = nbr.data_ptr<int32_t>();
  // Mirror symmetry: j is i's neighbour at offset k iff i is j's at K-1-k, so only the
  // offsets before the centre are searched; each (j, K-1-k) is written by one i only.
  // One pass over the sorted sites keeps a walking pointer per offset.
  std::vector<int64_t> delta(centre);
  for (int64_t k = 0; k < centre; ++k) delta[k] = (off[3 * k] * g.Y + off[3 * k + 1]) * g.Z + off[3 * k + 2];
  int64_t reach[3] = {0, 0, 0};  // sites at least this far from every face need no bounds checks
  for (int64_t k = 0; k < K; ++k)
    for (int d = 0; d < 3; ++d) reach[d] = std::max(reach[d], std::abs(off[3 * k + d]));
  at::parallel_for(0, n, 2048, [&](int64_t a, int64_t b) {
    std::vector<int64_t> jp(centre);
    for (int64_t k = 0; k < centre; ++k) jp[k] = std::lower_bound(keys, keys + n, keys[a] + delta[k]) - keys;
    for (int64_t p = a; p < b; ++p) {
      const int64_t i = s.row(p);
      const int32_t* q = c + 4 * i;
      m[i * K + centre] = (int32_t)i;
      const bool interior = q[1] >= reach[0] && q[1] < g.X - reach[0] && q[2] >= reach[1] &&
                            q[2] < g.Y - reach[1] && q[3] >= reach[2] && q[3] < g.Z - reach[2];
      for (int64_t k = 0; k < centre; ++k) {
        if (!interior && !g.inside(q[1] + off[3 * k], q[2] + off[3 * k + 1], q[3] + off[3 * k + 2])) continue;
        const int64_t target = keys[p] + delta[k];
        int64_t j = jp[k];
        while (keys[j] < target) ++j;
        jp[k] = j;
        if (keys[j] == target) {
          const int64_t r = s.row(j);
          m[i * K + k] = (int32_t)r;
          m[r * K + (K - 1 - k)] = (int32_t)i;
        }
      }
    }
  });
  return nbr;
}

namespace {

// One axis of a strided (or transposed) conv's site rule as a table: the output coordinate an
// input coordinate reaches through each of the kernel's taps along the axis, or -1 (map_rules.h:
// reach_axis, then the output grid's bounds). Taps are the kernel's indices along the axis.
struct AxisTable {
  std::vector<int32_t> to;  // [taps][extent]
  int64_t extent = 0;
  inline const int32_t* tap(int64_t t) const { return to.data() + t * extent; }
};

AxisTable axis_table(int64_t extent, int64_t out_extent, int64_t taps, int64_t dil, int64_t st, int64_t pd,
                     bool transposed) {
  AxisTable a;
  a.extent = extent;
  a.to.resize(taps * extent);
  for (int64_t t = 0; t < taps; ++t)
    for (int64_t x = 0; x < extent; ++x) {
      int64_t o;
      const bool hit = reach_axis(x, st, pd, t * dil, !transposed, &o) && o >= 0 && o < out_extent;
      a.to[t * extent + x] = hit ? (int32_t)o : -1;
    }
  return a;
}

// f(k, key) for every offset k through which the input site q = (b, x, y, z) reaches an output
// site, key its key in the output grid go; offsets in weight order (x tap slowest).
template <typename F>
inline void for_each_output(const int32_t* q, const AxisTable* ax, const int64_t* ks, const Grid& go, const F& f) {
  const int32_t* tx = ax[0].to.data() + q[1];
  for (int64_t i = 0; i < ks[0]; ++i) {
    const int32_t ox = tx[i * ax[0].extent];
    if (ox < 0) continue;
    const int32_t* ty = ax[1].to.data() + q[2];
    for (int64_t j = 0; j < ks[1]; ++j) {
      const int32_t oy = ty[j * ax[1].extent];
      if (oy < 0) continue;
      const int64_t row = (q[0] * go.X + ox) * go.Y + oy;
      const int32_t* tz = ax[2].to.data() + q[3];
      for (int64_t l = 0; l < ks[2]; ++l) {
        const int32_t oz = tz[l * ax[2].extent];
        if (oz >= 0) f((i * ks[1] + j) * ks[2] + l, row * go.Z + oz);
      }
    }
  }
}

}  // namespace

// Output sites are the set bits of a bitmap over the output grid (every input marks the sites
// it reaches, an integer OR: the bitmap is the same in any order), so they come out in
// (b, x, y, z) order without a sort; a site's row is its rank (popcounts of the words before
// it). Then each input writes its own entries of the map: for a fixed offset the rule is
// injective, so each (output, offset) entry has one writer. Grids too large for a bitmap take
// the sorted candidate keys instead.
std::tuple<at::Tensor, at::Tensor> conv_map_cpu(const at::Tensor& coords, at::IntArrayRef spatial_shape,
                                                int64_t batch_size, at::IntArrayRef kernel_size,
                                                at::IntArrayRef stride, at::IntArrayRef padding,
                                                at::IntArrayRef dilation, at::IntArrayRef out_shape,
                                                bool transposed) {
  check_conv_map_args(coords, kernel_size, stride, padding, dilation, out_shape);
  const Grid g = make_grid(batch_size, spatial_shape), go = make_grid(batch_size, out_shape);
  const int64_t n = coords.size(0);
  const int64_t ks[3] = {kernel_size[0], kernel_size[1], kernel_size[2]};
  const int64_t K = ks[0] * ks[1] * ks[2];
  if (n == 0) return {at::empty({0, 4}, at::kInt), at::empty({0, K}, at::kInt)};
  const SortedCoords s = sort_coords(coords, g);  // inside the grid, no duplicates
  const int32_t* c = coords.data_ptr<int32_t>();
  const int64_t in_ext[3] = {g.X, g.Y, g.Z}, out_ext[3] = {go.X, go.Y, go.Z};
  AxisTable ax[3];
  for (int d = 0; d < 3; ++d)
    ax[d] = axis_table(in_ext[d], out_ext[d], ks[d], dilation[d], stride[d], padding[d], transposed);

  const int64_t n_keys = go.num_keys(), n_words = (n_keys + 63) / 64;
  std::vector<int64_t> out_keys;  // the sorted grid's keys (bitmap path: empty)
  std::vector<uint64_t> bits;
  std::vector<int64_t> rank;  // bitmap path: set bits before each word
  int64_t m_out = 0;
  if (n_words <= std::min<int64_t>(int64_t(1) << 23, 2 * n * K + (1 << 16))) {  // at most 64 MiB
    bits.assign(n_words, 0);
    uint64_t* bw = bits.data();
    at::parallel_for(0, n, 2048, [&](int64_t a, int64_t b) {
      for (int64_t i = a; i < b; ++i)
        for_each_output(c + 4 * i, ax, ks, go, [&](int64_t, int64_t key) {
          __atomic_fetch_or(bw + (key >> 6), uint64_t(1) << (key & 63), __ATOMIC_RELAXED);
        });
    });
    m_out = bitmap_ranks(bw, n_words, rank);
  } else {
    std::vector<int64_t> cand;
    for (int64_t i = 0; i < n; ++i)
      for_each_output(c + 4 * i, ax, ks, go, [&](int64_t, int64_t key) { cand.push_back(key); });
    out_keys = sorted_unique(cand.data(), (int64_t)cand.size(), n_keys);
    m_out = (int64_t)out_keys.size();
  }
  auto out_coords = at::empty({m_out, 4}, at::kInt);
  auto nbr = at::full({m_out, K}, -1, at::kInt);
  int32_t* oc = out_coords.data_ptr<int32_t>();
  int32_t* m = nbr.data_ptr<int32_t>();
  if (!bits.empty()) {
    bitmap_for_each(bits.data(), rank.data(), n_words, [&](int64_t key, int64_t r) { go.decode(key, oc + 4 * r); });
  } else {
    at::parallel_for(0, m_out, 1024, [&](int64_t a, int64_t b) {
      for (int64_t q = a; q < b; ++q) go.decode(out_keys[q], oc + 4 * q);
    });
  }
  const int64_t* rk = rank.data();
  const uint64_t* bw = bits.data();
  auto row_of = [&](int64_t key) -> int64_t {
    if (bw) return bitmap_rank(bw, rk, key);
    return std::lower_bound(out_keys.begin(), out_keys.end(), key) - out_keys.begin();
  };
  if (bits.empty()) bw = nullptr;
  at::parallel_for(0, n, 2048, [&](int64_t a, int64_t b) {
    for (int64_t i = a; i < b; ++i)
      for_each_output(c + 4 * i, ax, ks, go, [&](int64_t k, int64_t key) { m[row_of(key) * K + k] = (int32_t)i; });
  });
  (void)s;
  return {out_coords, nbr};
}

at::Tensor invert_map_cpu(const at::Tensor& nbr, int64_t n_in) {
  check_map(nbr);
  check_map_entries(nbr, n_in, "n_in = " + std::to_string(n_in));
  const int64_t n_out = nbr.size(0), K = nbr.size(1);
  auto out = at::full({n_in, K}, -1, at::kInt);
  const int32_t* m = nbr.data_ptr<int32_t>();
  int32_t* o = out.data_ptr<int32_t>();
  // For a fixed offset the map is injective both ways, so each (j, k) is written once.
  at::parallel_for(0, n_out, 2048, [&](int64_t a, int64_t b) {
    for (int64_t i = a; i < b; ++i)
      for (int64_t k = 0; k < K; ++k) {
        const int32_t j = m[i * K + k];
        if (j >= 0) o[(int64_t)j * K + k] = (int32_t)i;
      }
  });
  return out;
}

}  // namespace sgn

TORCH_LIBRARY_IMPL(sgn, CPU, m) {
  m.impl("subm_map", &sgn::subm_map_cpu);
  m.impl("conv_map", &sgn::conv_map_cpu);
  m.impl("invert_map", &sgn::invert_map_cpu);
}
