// Coordinate hashing: what the kernel-map builders use.
#pragma once

#include "common.h"
#include "hash/hash_table.h"

namespace sgn {

void check_coords(const at::Tensor& coords);
std::vector<int64_t> pack_coords(const at::Tensor& coords, const Grid& g);

std::tuple<at::Tensor, at::Tensor> hash_build(const at::Tensor& keys, int64_t capacity);
at::Tensor hash_query(const at::Tensor& table_keys, const at::Tensor& table_vals, const at::Tensor& queries);
std::tuple<at::Tensor, at::Tensor, at::Tensor> unique_coords_cpu(const at::Tensor& coords);

}  // namespace sgn
