"""Fake (meta) kernels of the C++ ops, so ``torch.compile`` / ``FakeTensorMode`` can trace them.

Output sizes that depend on the data (new output sites, unique rows) are dynamic sizes.
"""

from __future__ import annotations

import math

import torch


def register() -> None:
    lib = "sgn::"

    @torch.library.register_fake(lib + "hash_build")
    def _(keys, capacity):
        cap = capacity if capacity > 0 else torch.library.get_ctx().new_dynamic_size()  # 2n, rounded up
        return keys.new_empty(cap), keys.new_empty(cap, dtype=torch.int32)

    @torch.library.register_fake(lib + "hash_query")
    def _(table_keys, table_vals, queries):
        return queries.new_empty(queries.numel(), dtype=torch.int32)

    @torch.library.register_fake(lib + "subm_map")
    def _(coords, spatial_shape, batch_size, kernel_size, dilation):
        return coords.new_empty(coords.shape[0], math.prod(kernel_size), dtype=torch.int32)

    @torch.library.register_fake(lib + "conv_map")
    def _(coords, spatial_shape, batch_size, kernel_size, stride, padding, dilation, out_shape, transposed=False):
        m = torch.library.get_ctx().new_dynamic_size()
        k = math.prod(kernel_size)
        return coords.new_empty(m, 4, dtype=torch.int32), coords.new_empty(m, k, dtype=torch.int32)

    @torch.library.register_fake(lib + "invert_map")
    def _(nbr, n_in):
        return nbr.new_empty(n_in, nbr.shape[1])

    @torch.library.register_fake(lib + "conv_forward")
    def _(x, weight, bias, nbr, centre, algo=0, reverse=False, check_map=True):
        return x.new_empty(nbr.shape[0], weight.shape[2])

    @torch.library.register_fake(lib + "conv_weight_grad")
    def _(x, grad_out, nbr, centre, algo=0, check_map=True):
        return x.new_empty(nbr.shape[1], x.shape[1], grad_out.shape[1])

    @torch.library.register_fake(lib + "pool_forward")
    def _(x, nbr, mode, check_map=True):
        return x.new_empty(nbr.shape[0], x.shape[1]), x.new_empty(nbr.shape[0] if mode == 1 else 0, x.shape[1],
                                                                  dtype=torch.long)

    @torch.library.register_fake(lib + "pool_max_backward")
    def _(grad, arg, nbr_t, check_map=True):
        return grad.new_empty(nbr_t.shape[0], grad.shape[1])

    @torch.library.register_fake(lib + "scatter_sum")
    def _(src, index, dim_size):
        return src.new_empty(dim_size, src.shape[1])

    @torch.library.register_fake(lib + "scatter_count")
    def _(index, dim_size):
        return index.new_empty(dim_size)

    @torch.library.register_fake(lib + "scatter_max")
    def _(src, index, dim_size):
        return src.new_empty(dim_size, src.shape[1]), index.new_empty(dim_size, src.shape[1])

    @torch.library.register_fake(lib + "unique_coords")
    def _(coords):
        u = torch.library.get_ctx().new_dynamic_size()
        return (coords.new_empty(u, 4), coords.new_empty(coords.shape[0], dtype=torch.long),
                coords.new_empty(u, dtype=torch.long))

    @torch.library.register_fake(lib + "upsample_head")
    def _(x, norm_weight, norm_bias, weight, bias, eps):
        B, X, Y, Z, _ = x.shape
        return x.new_empty(B, 2 * X, 2 * Y, 2 * Z, weight.shape[0])

    @torch.library.register_fake(lib + "batch_norm_relu")
    def _(x, weight, bias, running_mean, running_var, training, momentum, eps, relu):
        return torch.empty_like(x), x.new_empty(x.shape[1]), x.new_empty(x.shape[1])

    @torch.library.register_fake(lib + "batch_norm_relu_backward")
    def _(grad, x, y, weight, mean, invstd, training, relu, need_input, need_params):
        params = x.shape[1] if need_params and weight is not None else 0
        return (torch.empty_like(x) if need_input else x.new_empty(0)), x.new_empty(params), x.new_empty(params)

    @torch.library.register_fake(lib + "point_mlp_voxelize")
    def _(points, points_batch, lower, upper, grid_size, batch_size, voxel_size, box_eps, weight, bias, norm_weight,
          norm_bias, eps):
        u = torch.library.get_ctx().new_dynamic_size()
        return points.new_empty(u, 4, dtype=torch.int32), points.new_empty(u, weight.shape[0])

    @torch.library.register_fake(lib + "voxelize")
    def _(points, voxel_size, range_min, grid_size, point_axes, max_voxels, max_points, empty_mean=False,
          voxel_dtype=None):
        m = torch.library.get_ctx().new_dynamic_size()
        dtype = points.dtype if voxel_dtype is None else voxel_dtype
        return (points.new_empty(m, max_points, points.shape[1], dtype=dtype),
                points.new_empty(m, len(point_axes), dtype=torch.int32), points.new_empty(m, dtype=torch.int32),
                points.new_empty(points.shape[0], dtype=torch.long))
