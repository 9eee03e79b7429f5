"""Sparse convolution with autograd, given a kernel map (:mod:`sgn.sparse.kernel_maps`).

The conv is ``out[i] = bias + sum_k x[nbr[i, k]] @ W[k]`` with ``W [K, Cin, Cout]``; its input
gradient is the same conv over the transposed map with ``W[k]^T``.
"""

from __future__ import annotations

import functools
import math

import torch
import torch._dynamo

from sgn.sparse import ops
from sgn.sparse.geometry import expand, grid_geometry, lift
from sgn.sparse.kernel_maps import KernelMap, inverse_record, strided_kernel_map, subm_kernel_map
from sgn.sparse.tensor import SparseTensor


def eager_under_dynamo(fn):
    """Run ``fn`` eagerly inside ``torch.compile``: a sparse layer builds and caches kernel maps
    in Python (per coordinate set) and calls custom ops that nothing could fuse, so dynamo steps
    over it (a graph break) rather than tracing the cache; ``torch.export`` (non-strict) traces
    it as it is. The row tensors it takes and gives (a sparse tensor's features and coordinates,
    and any tensor of 1 or 2 dims) have a per-frame row count: their first dimension is marked
    dynamic, so that the compiled code after the break takes any count from the first call on
    (the dense tensors around them keep their static shapes)."""

    @functools.wraps(fn)
    def run(*args, **kwargs):
        out = fn(*args, **kwargs)
        for t in _row_tensors((args, tuple(kwargs.values()), out)):
            torch._dynamo.maybe_mark_dynamic(t, 0)
        return out

    return torch.compiler.disable(run, recursive=True)


def _row_tensors(value):
    """The row tensors in ``value`` (nested tuples / lists / dicts / sparse tensors)."""
    if isinstance(value, SparseTensor):
        yield value.features
        yield value.coords
    elif hasattr(value, "sparse_rows"):  # another library's sparse tensor (sgn.compat)
        yield from value.sparse_rows()
    elif isinstance(value, torch.Tensor):
        if 1 <= value.dim() <= 2:
            yield value
    elif isinstance(value, (tuple, list)):
        for v in value:
            yield from _row_tensors(v)
    elif isinstance(value, dict):
        for v in value.values():
            yield from _row_tensors(v)


class _SparseConvFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, weight, bias, kmap: KernelMap):
        ctx.kmap = kmap
        ctx.has_bias = bias is not None
        ctx.save_for_backward(x, weight)
        algo = ops.conv_algo(x.device.type)
        ctx.algo = algo
        return ops.conv_forward(x, weight, bias, kmap.nbr, kmap.centre, algo, False, not kmap.checked)

    @staticmethod
    def backward(ctx, grad_out):
        x, weight = ctx.saved_tensors
        kmap: KernelMap = ctx.kmap
        grad_out = grad_out.contiguous()
        gx = gw = gb = None
        if ctx.needs_input_grad[0]:
            wt = weight.transpose(1, 2).contiguous()
            # the forward checked the map (or sgn.sparse built it): the transpose holds too
            if kmap.symmetric:  # the transposed map is the map itself with offsets mirrored
                gx = ops.conv_forward(grad_out, wt, None, kmap.nbr, kmap.centre, ctx.algo, True, False)
            else:
                gx = ops.conv_forward(grad_out, wt, None, kmap.transposed(), kmap.centre, ctx.algo, False, False)
        if ctx.needs_input_grad[1]:
            gw = ops.conv_weight_grad(x, grad_out, kmap.nbr, kmap.centre, ctx.algo, False)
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
        raise ValueError(f"features are {features.dtype} but the weight is {weight.dtype}: cast the features "
                         f"(.to({weight.dtype})) or the network (.to({features.dtype})), or run the network under "
                         "torch.autocast")
    return _SparseConvFn.apply(features.contiguous(), weight.contiguous(),
                               None if bias is None else bias.contiguous(), kmap)


@eager_under_dynamo
def sparse_conv(x: SparseTensor, weight: torch.Tensor, bias: torch.Tensor | None, kernel_size, stride=1,
                padding=0, dilation=1, subm: bool = False, indice_key: str | None = None) -> SparseTensor:
    """Sparse conv of ``x`` (1 to 3 spatial dims) with weight ``[Cout, *kernel_size, Cin]`` ->
    ``SparseTensor``: submanifold (the input's sites) or strided (the dense conv's output sites
    whose receptive field holds an input)."""
    k, s, p, d = grid_geometry(x.ndim, kernel_size, stride, padding, dilation)
    w = _weight_kio(weight, k, x)
    if subm:
        # a one-tap kernel has no neighbourhood to name (as in spconv, its indice_key is unused)
        kmap = subm_kernel_map(x, k, d, indice_key if math.prod(k) > 1 else None)
        return x.derive(conv_with_map(x.features, w, bias, kmap))
    rec = strided_kernel_map(x, k, s, p, d, indice_key)
    out = conv_with_map(x.features, w, bias, rec.kmap)
    return x.derive(out, rec.out_coords, rec.out_shape, rec.out_token)


@eager_under_dynamo
def sparse_conv_transpose(x: SparseTensor, weight: torch.Tensor, bias: torch.Tensor | None, kernel_size, stride=1,
                          padding=0, dilation=1, output_padding=0, indice_key: str | None = None) -> SparseTensor:
    """Transposed sparse conv, weight ``[Cout, *kernel_size, Cin]``: outputs at every site the
    kernel reaches from an input (``o = i * stride - padding + k * dilation``, inside the output
    grid of ``conv_transpose{1,2,3}d``), the values of ``conv_transpose`` there."""
    k, s, p, d = grid_geometry(x.ndim, kernel_size, stride, padding, dilation)
    op = lift(expand(output_padding, x.ndim, "output_padding"), 0)
    w = _weight_kio(weight, k, x)
    rec = strided_kernel_map(x, k, s, p, d, indice_key, output_padding=op)
    out = conv_with_map(x.features, w, bias, rec.kmap)
    return x.derive(out, rec.out_coords, rec.out_shape, rec.out_token)


@eager_under_dynamo
def sparse_inverse_conv(x: SparseTensor, weight: torch.Tensor, bias: torch.Tensor | None, kernel_size,
                        indice_key: str) -> SparseTensor:
    """Inverse of the strided (or transposed) conv or pool named ``indice_key``: restores its
    input sites exactly."""
    k = grid_geometry(x.ndim, kernel_size)[0]
    layer = f"SparseInverseConv{x.ndim}d"
    rec = inverse_record(x, indice_key, layer)
    if rec.kernel_size != k:
        raise ValueError(f"{layer} kernel_size {k[: x.ndim]} differs from the kernel_size "
                         f"{rec.kernel_size[: x.ndim]} of the conv with indice_key {indice_key!r}")
    w = _weight_kio(weight, k, x)
    out = conv_with_map(x.features, w, bias, rec.kmap.reversed())
    return x.derive(out, rec.in_coords, rec.in_shape, rec.in_token)


def _weight_kio(weight: torch.Tensor, kernel_size: tuple[int, int, int], x: SparseTensor) -> torch.Tensor:
    """``[Cout, *kernel, Cin]`` (``x.ndim`` kernel axes) -> ``[K, Cin, Cout]`` (differentiable)."""
    kernel = tuple(kernel_size[: x.ndim])
    if weight.dim() != x.ndim + 2 or tuple(weight.shape[1:-1]) != kernel:
        raise ValueError(f"weight must be [out, {', '.join(str(v) for v in kernel)}, in], got {tuple(weight.shape)}")
    if x.features.shape[1] != weight.shape[-1]:
        raise ValueError(f"input has {x.features.shape[1]} channels, the layer expects {weight.shape[-1]}")
    if x.features.device != weight.device:
        raise ValueError(f"input is on {x.features.device} but the weight on {weight.device}")
    k = math.prod(kernel)
    return weight.reshape(weight.shape[0], k, weight.shape[-1]).permute(1, 2, 0)
