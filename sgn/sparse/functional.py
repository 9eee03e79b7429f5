"""Functional sparse ops with autograd; owns the kernel-map cache and dataflow choice.

Kernel map: ``nbr [N_out, K] int32``, the input row read by output row i at kernel
offset k (weight order: x slowest, z fastest), or -1. The conv is
``out[i] = bias + sum_k x[nbr[i, k]] @ W[k]`` with ``W [K, Cin, Cout]``; its input
gradient is the same conv over the transposed map with ``W[k]^T``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import torch

from sgn.sparse import ops
from sgn.sparse.geometry import check_key_range, conv_output_shape, triple
from sgn.sparse.tensor import SparseTensor, new_coord_token


@dataclass
class KernelMap:
    """A cached kernel map from ``n_in`` input sites to ``nbr.shape[0]`` output sites."""

    nbr: torch.Tensor                  # [N_out, K] int32
    n_in: int
    centre: int = -1                   # offset with nbr[:, centre] == arange (submanifold), else -1
    symmetric: bool = False            # nbr^T == nbr with offsets mirrored (submanifold, odd kernel)
    _transposed: torch.Tensor | None = field(default=None, repr=False)

    def transposed(self) -> torch.Tensor:
        """``[N_in, K]``: the output row that reads input j at offset k, or -1."""
        if self._transposed is None:
            if self.symmetric:
                self._transposed = self.nbr.flip(1).contiguous()
            else:
                self._transposed = ops.invert_map(self.nbr, self.n_in)
        return self._transposed

    def reversed(self) -> "KernelMap":
        """The map of the inverse conv: outputs and inputs swapped, offsets kept."""
        return KernelMap(self.transposed(), self.nbr.shape[0], self.centre, self.symmetric, self.nbr)

    @property
    def num_pairs(self) -> int:
        return int((self.nbr >= 0).sum())


@dataclass
class _ConvRecord:
    """What a strided conv leaves in the cache for the inverse conv sharing its ``indice_key``."""

    kmap: KernelMap
    kernel_size: tuple[int, int, int]
    out_coords: torch.Tensor
    in_coords: torch.Tensor
    in_shape: tuple[int, int, int]
    in_token: int
    out_token: int
    out_shape: tuple[int, int, int]


class _SparseConvFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, weight, bias, kmap: KernelMap):
        ctx.kmap = kmap
        ctx.has_bias = bias is not None
        ctx.save_for_backward(x, weight)
        return ops.conv_forward(x, weight, bias, kmap.nbr, kmap.centre)

    @staticmethod
    def backward(ctx, grad_out):
        x, weight = ctx.saved_tensors
        kmap: KernelMap = ctx.kmap
        grad_out = grad_out.contiguous()
        gx = gw = gb = None
        if ctx.needs_input_grad[0]:
            wt = weight.transpose(1, 2).contiguous()
            if kmap.symmetric:  # the transposed map is the map itself with offsets mirrored
                gx = ops.conv_forward(grad_out, wt, None, kmap.nbr, kmap.centre, 0, True)
            else:
                gx = ops.conv_forward(grad_out, wt, None, kmap.transposed(), kmap.centre)
        if ctx.needs_input_grad[1]:
            gw = ops.conv_weight_grad(x, grad_out, kmap.nbr, kmap.centre)
        if ctx.has_bias and ctx.needs_input_grad[2]:
            gb = grad_out.sum(0)
        return gx, gw, gb, None


def _autocast_dtype(device_type: str) -> torch.dtype | None:
    """The autocast dtype in force for ``device_type``, or None."""
    if device_type in ("cuda", "cpu") and torch.is_autocast_enabled(device_type):
        return torch.get_autocast_dtype(device_type)
    return None


def conv_with_map(features: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None,
                  kmap: KernelMap) -> torch.Tensor:
    """Apply a conv given its map. features ``[N_in, Cin]``, weight ``[K, Cin, Cout]`` -> ``[N_out, Cout]``.

    Under autocast the conv runs in the autocast dtype, like ``F.conv3d``: features, weight and
    bias are cast to it (differentiably) and the output has it; the kernels accumulate in float32.
    Outside autocast features and weight must share a dtype."""
    amp = _autocast_dtype(features.device.type)
    if amp is not None and features.is_floating_point():
        features, weight = features.to(amp), weight.to(amp)
        bias = None if bias is None else bias.to(amp)
    if features.shape[0] != kmap.n_in:
        raise ValueError(f"features has {features.shape[0]} rows, the kernel map expects {kmap.n_in}")
    if weight.shape[0] != kmap.nbr.shape[1]:
        raise ValueError(f"weight has {weight.shape[0]} kernel offsets, the kernel map {kmap.nbr.shape[1]}")
    if features.shape[1] != weight.shape[1]:
        raise ValueError(f"features have {features.shape[1]} channels, the weight expects {weight.shape[1]}")
    if features.dtype != weight.dtype:
        raise ValueError(f"features are {features.dtype} but the weight is {weight.dtype}")
    return _SparseConvFn.apply(features.contiguous(), weight.contiguous(),
                               None if bias is None else bias.contiguous(), kmap)


def _check_key(x: SparseTensor, key: str | None, kind: str) -> None:
    if key is None:
        return
    prev = x._cache.get(("indice_key", key))
    if prev is not None and prev[0] != kind:
        raise ValueError(f"indice_key {key!r} already names a {prev[0]} map, cannot reuse it for a {kind} conv")


def subm_kernel_map(x: SparseTensor, kernel_size: Sequence[int], dilation: Sequence[int],
                    indice_key: str | None = None) -> KernelMap:
    """The submanifold map of ``x`` (cached per coordinate set, kernel and dilation)."""
    kernel_size, dilation = tuple(kernel_size), tuple(dilation)
    if any(k % 2 == 0 for k in kernel_size):
        raise ValueError(f"submanifold conv needs an odd kernel_size, got {kernel_size}")
    cache_key = (x._token, "subm", kernel_size, dilation)
    kmap = x._cache.get(cache_key)
    if kmap is None:
        _check_key(x, indice_key, "subm")
        n = x.coords.shape[0]
        k_total = kernel_size[0] * kernel_size[1] * kernel_size[2]
        if k_total == 1:
            nbr = torch.arange(n, dtype=torch.int32, device=x.coords.device).unsqueeze(1)
        else:
            nbr = ops.subm_map(x.coords.contiguous(), list(x.spatial_shape), x.batch_size,
                               list(kernel_size), list(dilation))
        kmap = KernelMap(nbr, n, centre=k_total // 2, symmetric=True)
        x._cache[cache_key] = kmap
    if indice_key is not None:
        x._cache[("indice_key", indice_key)] = ("subm", cache_key)
    return kmap


def strided_kernel_map(x: SparseTensor, kernel_size, stride, padding, dilation,
                       indice_key: str | None = None) -> _ConvRecord:
    """The map of a generalized (strided) conv of ``x`` and its output sites (cached)."""
    out_shape = conv_output_shape(x.spatial_shape, kernel_size, stride, padding, dilation)
    cache_key = (x._token, "conv", tuple(kernel_size), tuple(stride), tuple(padding), tuple(dilation))
    rec = x._cache.get(cache_key)
    if rec is None:
        _check_key(x, indice_key, "conv")
        out_coords, nbr = ops.conv_map(x.coords.contiguous(), list(x.spatial_shape), x.batch_size,
                                       list(kernel_size), list(stride), list(padding), list(dilation),
                                       list(out_shape))
        rec = _ConvRecord(KernelMap(nbr, x.coords.shape[0]), tuple(kernel_size), out_coords, x.coords,
                          x.spatial_shape, x._token, new_coord_token(), out_shape)
        x._cache[cache_key] = rec
    if indice_key is not None:
        x._cache[("indice_key", indice_key)] = ("conv", cache_key)
    return rec


def inverse_record(x: SparseTensor, indice_key: str) -> _ConvRecord:
    entry = x._cache.get(("indice_key", indice_key))
    if entry is None or entry[0] != "conv":
        raise ValueError(f"SparseInverseConv3d: no strided SparseConv3d with indice_key {indice_key!r} "
                         "ran on an ancestor of this tensor")
    rec: _ConvRecord = x._cache[entry[1]]
    if rec.out_token != x._token:
        raise ValueError(f"SparseInverseConv3d: the input's sites are not the output sites of the conv with "
                         f"indice_key {indice_key!r}")
    return rec


def sparse_conv(x: SparseTensor, weight: torch.Tensor, bias: torch.Tensor | None, kernel_size, stride=1,
                padding=0, dilation=1, subm: bool = False, indice_key: str | None = None) -> SparseTensor:
    """Sparse conv of ``x`` with weight ``[Cout, kx, ky, kz, Cin]`` -> ``SparseTensor``."""
    kernel_size, stride = triple(kernel_size, "kernel_size"), triple(stride, "stride")
    padding, dilation = triple(padding, "padding"), triple(dilation, "dilation")
    w = _weight_kio(weight, kernel_size, x)
    if subm:
        kmap = subm_kernel_map(x, kernel_size, dilation, indice_key)
        out = conv_with_map(x.features, w, bias, kmap)
        return SparseTensor(out, x.coords, x.spatial_shape, x.batch_size, check=False,
                            _cache=x._cache, _token=x._token)
    rec = strided_kernel_map(x, kernel_size, stride, padding, dilation, indice_key)
    out = conv_with_map(x.features, w, bias, rec.kmap)
    return SparseTensor(out, rec.out_coords, rec.out_shape, x.batch_size, check=False,
                        _cache=x._cache, _token=rec.out_token)


def sparse_inverse_conv(x: SparseTensor, weight: torch.Tensor, bias: torch.Tensor | None, kernel_size,
                        indice_key: str) -> SparseTensor:
    """Inverse of the strided conv named ``indice_key``: restores its input sites exactly."""
    kernel_size = triple(kernel_size, "kernel_size")
    rec = inverse_record(x, indice_key)
    if rec.kernel_size != kernel_size:
        raise ValueError(f"SparseInverseConv3d kernel_size {kernel_size} differs from the kernel_size "
                         f"{rec.kernel_size} of the conv with indice_key {indice_key!r}")
    w = _weight_kio(weight, kernel_size, x)
    out = conv_with_map(x.features, w, bias, rec.kmap.reversed())
    return SparseTensor(out, rec.in_coords, rec.in_shape, x.batch_size, check=False,
                        _cache=x._cache, _token=rec.in_token)


def _weight_kio(weight: torch.Tensor, kernel_size, x: SparseTensor) -> torch.Tensor:
    """``[Cout, kx, ky, kz, Cin]`` -> ``[K, Cin, Cout]`` (differentiable)."""
    if weight.dim() != 5 or tuple(weight.shape[1:4]) != tuple(kernel_size):
        raise ValueError(f"weight must be [out, {kernel_size[0]}, {kernel_size[1]}, {kernel_size[2]}, in], "
                         f"got {tuple(weight.shape)}")
    if x.features.shape[1] != weight.shape[4]:
        raise ValueError(f"input has {x.features.shape[1]} channels, the layer expects {weight.shape[4]}")
    if x.features.device != weight.device:
        raise ValueError(f"input is on {x.features.device} but the weight on {weight.device}")
    k = kernel_size[0] * kernel_size[1] * kernel_size[2]
    return weight.permute(1, 2, 3, 4, 0).reshape(k, weight.shape[4], weight.shape[0])


# ---------------------------------------------------------------------------- scatter


def _check_scatter(src: torch.Tensor, index: torch.Tensor, dim_size: int) -> None:
    if src.dim() != 2:
        raise ValueError(f"src must be [N, C], got shape {tuple(src.shape)}")
    if index.dim() != 1 or index.shape[0] != src.shape[0] or index.dtype != torch.long:
        raise ValueError(f"index must be int64 [N] with N = {src.shape[0]}, got {index.dtype} {tuple(index.shape)}")
    if index.device != src.device:
        raise ValueError(f"index is on {index.device} but src on {src.device}")
    if dim_size < 0:
        raise ValueError(f"dim_size must be >= 0, got {dim_size}")
    if index.numel():
        lo, hi = torch.stack(torch.aminmax(index)).tolist()  # one host sync for both ends
        if lo < 0 or hi >= dim_size:
            raise ValueError(f"index values must be in [0, {dim_size}), got [{lo}, {hi}]")


class _ScatterSumFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, src, index, dim_size):
        ctx.save_for_backward(index)
        return ops.scatter_sum(src, index, dim_size)

    @staticmethod
    def backward(ctx, grad):
        (index,) = ctx.saved_tensors
        return grad.index_select(0, index), None, None


class _ScatterMeanFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, src, index, dim_size):
        count = ops.scatter_count(index, dim_size).clamp_(min=1).to(src.dtype).unsqueeze(1)
        ctx.save_for_backward(index, count)
        return ops.scatter_sum(src, index, dim_size) / count

    @staticmethod
    def backward(ctx, grad):
        index, count = ctx.saved_tensors
        return (grad / count).index_select(0, index), None, None


class _ScatterMaxFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, src, index, dim_size):
        values, arg = ops.scatter_max(src, index, dim_size)
        ctx.n = src.shape[0]
        ctx.save_for_backward(arg)
        ctx.mark_non_differentiable(arg)
        return values, arg

    @staticmethod
    def backward(ctx, grad, _grad_arg):
        (arg,) = ctx.saved_tensors
        out = grad.new_zeros(ctx.n + 1, grad.shape[1])
        out.scatter_(0, arg, grad)  # each src row holds at most one slot's max: no collisions but row n
        return out[: ctx.n], None, None


def scatter_sum(src: torch.Tensor, index: torch.Tensor, dim_size: int) -> torch.Tensor:
    """Row sums per slot: src ``[N, C]``, index ``[N]`` int64 in ``[0, dim_size)`` -> ``[dim_size, C]``."""
    _check_scatter(src, index, dim_size)
    return _ScatterSumFn.apply(src.contiguous(), index.contiguous(), int(dim_size))


def scatter_mean(src: torch.Tensor, index: torch.Tensor, dim_size: int) -> torch.Tensor:
    """Row means per slot (empty slots 0): ``[N, C]`` -> ``[dim_size, C]``."""
    _check_scatter(src, index, dim_size)
    return _ScatterMeanFn.apply(src.contiguous(), index.contiguous(), int(dim_size))


def scatter_max(src: torch.Tensor, index: torch.Tensor, dim_size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-slot max and argmax (first row wins ties); empty slots: value 0, argmax ``N``."""
    _check_scatter(src, index, dim_size)
    return _ScatterMaxFn.apply(src.contiguous(), index.contiguous(), int(dim_size))


def unique_coords(coords: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Unique rows of ``[N, 4]`` int32 non-negative coords, sorted by (b, x, y, z).

    Returns ``(unique [U, 4] int32, inverse [N] int64, counts [U] int64)``."""
    if coords.dim() != 2 or coords.shape[1] != 4 or coords.dtype != torch.int32:
        raise ValueError(f"coords must be int32 [N, 4], got {coords.dtype} {tuple(coords.shape)}")
    if coords.shape[0]:
        lo = int(coords.min())
        if lo < 0:
            raise ValueError(f"coords must be non-negative, got a value {lo}")
        hi = (coords.max(0).values.long() + 1).tolist()
        check_key_range(hi[1:], hi[0])
    return ops.unique_coords(coords.contiguous())
