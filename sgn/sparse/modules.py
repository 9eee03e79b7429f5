"""``nn.Module`` wrappers: thin; the work is in ``sgn.sparse.conv`` and ``sgn.sparse.pool``.

Every layer exists in 1D, 2D and 3D (``SubMConv2d``, ``SparseConvTranspose3d``, ...); the
weight is spconv 2.x's ``[out, *kernel_size, in]``, so spconv checkpoints load as they are.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from sgn.sparse import batch_norm
from sgn.sparse import conv as F
from sgn.sparse.conv import eager_under_dynamo
from sgn.sparse import pool as P
from sgn.sparse.geometry import IntOr3, expand
from sgn.sparse.tensor import SparseTensor


def check_input(layer: nn.Module, x: SparseTensor, ndim: int, in_channels: int | None = None) -> None:
    """The input is a SparseTensor of ``ndim`` spatial dims (and ``in_channels`` channels)."""
    name = type(layer).__name__
    if not isinstance(x, SparseTensor):
        raise TypeError(f"{name} expects a SparseTensor, got {type(x).__name__}")
    if x.ndim != ndim:
        raise ValueError(f"{name} expects a {ndim}D SparseTensor, got spatial_shape {x.spatial_shape}")
    if in_channels is not None and x.features.shape[1] != in_channels:
        raise ValueError(f"{name}: input has {x.features.shape[1]} channels, the layer expects "
                         f"in_channels = {in_channels}")


class _SparseConvBase(nn.Module):
    ndim = 3

    def __init__(self, in_channels: int, out_channels: int, kernel_size: IntOr3, bias: bool):
        super().__init__()
        if in_channels <= 0 or out_channels <= 0:
            raise ValueError(f"channels must be positive, got in {in_channels}, out {out_channels}")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_size = expand(kernel_size, self.ndim, "kernel_size")
        # spconv 2.x layout, so spconv checkpoints load as they are
        self.weight = nn.Parameter(torch.empty(out_channels, *self.kernel_size, in_channels))
        self.bias = nn.Parameter(torch.empty(out_channels)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # as nn.Conv3d: kaiming-uniform(a=sqrt(5)) over fan_in = Cin * prod(kernel_size)
        fan_in = self.in_channels * math.prod(self.kernel_size)
        bound = 1.0 / math.sqrt(fan_in)
        nn.init.uniform_(self.weight, -bound, bound)
        if self.bias is not None:
            nn.init.uniform_(self.bias, -bound, bound)

    def _check_input(self, x: SparseTensor) -> None:
        check_input(self, x, self.ndim, self.in_channels)


class _SubMConv(_SparseConvBase):
    def __init__(self, in_channels: int, out_channels: int, kernel_size: IntOr3, dilation: IntOr3 = 1,
                 bias: bool = True, indice_key: str | None = None):
        super().__init__(in_channels, out_channels, kernel_size, bias)
        if any(k % 2 == 0 for k in self.kernel_size):
            raise ValueError(f"{type(self).__name__} needs an odd kernel_size, got {self.kernel_size}")
        self.dilation = expand(dilation, self.ndim, "dilation")
        self.indice_key = indice_key

    @eager_under_dynamo
    def forward(self, x: SparseTensor) -> SparseTensor:
        self._check_input(x)
        return F.sparse_conv(x, self.weight, self.bias, self.kernel_size, dilation=self.dilation, subm=True,
                             indice_key=self.indice_key)

    def extra_repr(self) -> str:
        return (f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
                f"dilation={self.dilation}, bias={self.bias is not None}, indice_key={self.indice_key!r}")


class _SparseConv(_SparseConvBase):
    def __init__(self, in_channels: int, out_channels: int, kernel_size: IntOr3, stride: IntOr3 = 1,
                 padding: IntOr3 = 0, dilation: IntOr3 = 1, bias: bool = True, indice_key: str | None = None):
        super().__init__(in_channels, out_channels, kernel_size, bias)
        self.stride = expand(stride, self.ndim, "stride")
        self.padding = expand(padding, self.ndim, "padding")
        self.dilation = expand(dilation, self.ndim, "dilation")
        self.indice_key = indice_key

    @eager_under_dynamo
    def forward(self, x: SparseTensor) -> SparseTensor:
        self._check_input(x)
        return F.sparse_conv(x, self.weight, self.bias, self.kernel_size, self.stride, self.padding,
                             self.dilation, subm=False, indice_key=self.indice_key)

    def extra_repr(self) -> str:
        return (f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, stride={self.stride}, "
                f"padding={self.padding}, dilation={self.dilation}, bias={self.bias is not None}, "
                f"indice_key={self.indice_key!r}")


class _SparseConvTranspose(_SparseConv):
    def __init__(self, in_channels: int, out_channels: int, kernel_size: IntOr3, stride: IntOr3 = 1,
                 padding: IntOr3 = 0, dilation: IntOr3 = 1, output_padding: IntOr3 = 0, bias: bool = True,
                 indice_key: str | None = None):
        super().__init__(in_channels, out_channels, kernel_size, stride, padding, dilation, bias, indice_key)
        self.output_padding = expand(output_padding, self.ndim, "output_padding")

    @eager_under_dynamo
    def forward(self, x: SparseTensor) -> SparseTensor:
        self._check_input(x)
        return F.sparse_conv_transpose(x, self.weight, self.bias, self.kernel_size, self.stride, self.padding,
                                       self.dilation, self.output_padding, self.indice_key)

    def extra_repr(self) -> str:
        return super().extra_repr() + f", output_padding={self.output_padding}"


class _SparseInverseConv(_SparseConvBase):
    def __init__(self, in_channels: int, out_channels: int, kernel_size: IntOr3, indice_key: str,
                 bias: bool = True):
        super().__init__(in_channels, out_channels, kernel_size, bias)
        if not indice_key:
            raise ValueError(f"{type(self).__name__} needs the indice_key of the conv it inverts")
        self.indice_key = indice_key

    @eager_under_dynamo
    def forward(self, x: SparseTensor) -> SparseTensor:
        self._check_input(x)
        return F.sparse_inverse_conv(x, self.weight, self.bias, self.kernel_size, self.indice_key)

    def extra_repr(self) -> str:
        return (f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
                f"bias={self.bias is not None}, indice_key={self.indice_key!r}")


class _SparsePool(nn.Module):
    ndim = 3
    mode = "max"

    def __init__(self, kernel_size: IntOr3, stride: IntOr3 | None = None, padding: IntOr3 = 0,
                 dilation: IntOr3 = 1, indice_key: str | None = None):
        super().__init__()
        self.kernel_size = expand(kernel_size, self.ndim, "kernel_size")
        self.stride = self.kernel_size if stride is None else expand(stride, self.ndim, "stride")
        self.padding = expand(padding, self.ndim, "padding")
        self.dilation = expand(dilation, self.ndim, "dilation")
        self.indice_key = indice_key

    @eager_under_dynamo
    def forward(self, x: SparseTensor) -> SparseTensor:
        check_input(self, x, self.ndim)
        pool = P.sparse_max_pool if self.mode == "max" else P.sparse_avg_pool
        return pool(x, self.kernel_size, self.stride, self.padding, self.dilation, self.indice_key)

    def extra_repr(self) -> str:
        return (f"kernel_size={self.kernel_size}, stride={self.stride}, padding={self.padding}, "
                f"dilation={self.dilation}, indice_key={self.indice_key!r}")


def _layer(base: type, ndim: int, name: str, doc: str, **attrs) -> type:
    return type(name, (base,), {"ndim": ndim, "__doc__": doc, "__module__": __name__, **attrs})


_SUBM_DOC = ("Submanifold conv: outputs exactly at the input sites. Odd ``kernel_size`` (int or tuple, "
             "anisotropic allowed, e.g. ``(1, 1, 3)``). ``SparseTensor [N, Cin] -> [N, Cout]``.")
_CONV_DOC = ("Generalized sparse conv: output sites are the sites of the dense conv's output grid whose "
             "receptive field holds an active input; output spatial shape as ``torch.nn.functional.conv{n}d``.")
_TRANSPOSE_DOC = ("Transposed sparse conv: output sites are every site the kernel reaches from an active input "
                  "(``o = i * stride - padding + k * dilation``); output spatial shape and values as "
                  "``torch.nn.functional.conv_transpose{n}d`` at those sites. Even kernels allowed.")
_INVERSE_DOC = ("Inverse of the strided ``SparseConv`` (or transposed conv, or pool) with the same "
                "``indice_key``: restores its input sites, as ``conv_transpose`` with that layer's "
                "stride / padding / dilation evaluated at those sites.")
_MAX_DOC = ("Sparse max pool: output sites as the strided conv of the same geometry; each output is the "
            "per-channel max over its active inputs (ties: the first offset). ``stride`` defaults to the kernel.")
_AVG_DOC = ("Sparse average pool: output sites as the strided conv of the same geometry; each output is the "
            "mean over its active inputs (inactive sites do not count). ``stride`` defaults to the kernel.")

SubMConv1d = _layer(_SubMConv, 1, "SubMConv1d", _SUBM_DOC)
SubMConv2d = _layer(_SubMConv, 2, "SubMConv2d", _SUBM_DOC)
SubMConv3d = _layer(_SubMConv, 3, "SubMConv3d", _SUBM_DOC)
SparseConv1d = _layer(_SparseConv, 1, "SparseConv1d", _CONV_DOC.format(n=1))
SparseConv2d = _layer(_SparseConv, 2, "SparseConv2d", _CONV_DOC.format(n=2))
SparseConv3d = _layer(_SparseConv, 3, "SparseConv3d", _CONV_DOC.format(n=3))
SparseConvTranspose1d = _layer(_SparseConvTranspose, 1, "SparseConvTranspose1d", _TRANSPOSE_DOC.format(n=1))
SparseConvTranspose2d = _layer(_SparseConvTranspose, 2, "SparseConvTranspose2d", _TRANSPOSE_DOC.format(n=2))
SparseConvTranspose3d = _layer(_SparseConvTranspose, 3, "SparseConvTranspose3d", _TRANSPOSE_DOC.format(n=3))
SparseInverseConv1d = _layer(_SparseInverseConv, 1, "SparseInverseConv1d", _INVERSE_DOC)
SparseInverseConv2d = _layer(_SparseInverseConv, 2, "SparseInverseConv2d", _INVERSE_DOC)
SparseInverseConv3d = _layer(_SparseInverseConv, 3, "SparseInverseConv3d", _INVERSE_DOC)
SparseMaxPool1d = _layer(_SparsePool, 1, "SparseMaxPool1d", _MAX_DOC)
SparseMaxPool2d = _layer(_SparsePool, 2, "SparseMaxPool2d", _MAX_DOC)
SparseMaxPool3d = _layer(_SparsePool, 3, "SparseMaxPool3d", _MAX_DOC)
SparseAvgPool1d = _layer(_SparsePool, 1, "SparseAvgPool1d", _AVG_DOC, mode="avg")
SparseAvgPool2d = _layer(_SparsePool, 2, "SparseAvgPool2d", _AVG_DOC, mode="avg")
SparseAvgPool3d = _layer(_SparsePool, 3, "SparseAvgPool3d", _AVG_DOC, mode="avg")

class SparseGlobalMaxPool(nn.Module):
    """Per batch element, the per-channel max over its sites: ``SparseTensor -> [B, C]`` dense
    (0 for a batch element without sites)."""

    def forward(self, x: SparseTensor) -> torch.Tensor:
        return P.global_max_pool(x)


class SparseGlobalAvgPool(nn.Module):
    """Per batch element, the per-channel mean over its sites: ``SparseTensor -> [B, C]`` dense
    (0 for a batch element without sites)."""

    def forward(self, x: SparseTensor) -> torch.Tensor:
        return P.global_avg_pool(x)


class ToDense(nn.Module):
    """``SparseTensor -> [B, C, *spatial_shape]`` (channels first)."""

    def forward(self, x: SparseTensor) -> torch.Tensor:
        return x.dense()


class SparseSequential(nn.Sequential):
    """A ``Sequential`` over a ``SparseTensor``: sparse layers (any module that takes a
    ``SparseTensor``, including another ``SparseSequential``) get the tensor; every other
    module (``BatchNorm1d``, ``ReLU``, ``Dropout``, ``Linear``, ...) gets its ``[N, C]`` features,
    and the result replaces them (a ``BatchNorm1d`` with the ``ReLU`` after it as one op:
    sgn.sparse.batch_norm). A module that returns a dense tensor (``ToDense``, global pools) ends
    the sparse part: what follows gets that tensor."""

    def forward(self, x):
        modules = list(self)
        skip = False
        for i, module in enumerate(modules):
            if skip:  # a ReLU the BatchNorm1d before it took over (sgn.sparse.batch_norm)
                skip = False
            elif isinstance(x, SparseTensor) and not takes_sparse(module):
                features, skip = batch_norm.feature_layer(modules, i, x.features)
                x = x.replace_features(features)
            else:
                x = module(x)
        return x


def takes_sparse(module: nn.Module) -> bool:
    """Whether ``module`` works on a SparseTensor (rather than on its features)."""
    return isinstance(module, (_SparseConvBase, _SparsePool, SparseGlobalMaxPool, SparseGlobalAvgPool, ToDense,
                               SparseSequential)) or getattr(module, "takes_sparse_tensor", False)
