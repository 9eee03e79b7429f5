"""``nn.Module`` wrappers: thin; the work is in ``sgn.sparse.conv``."""

from __future__ import annotations

import math

import torch
from torch import nn

from sgn.sparse import conv as F
from sgn.sparse.geometry import IntOr3, triple
from sgn.sparse.tensor import SparseTensor


class _SparseConvBase(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, kernel_size: IntOr3, bias: bool):
        super().__init__()
        if in_channels <= 0 or out_channels <= 0:
            raise ValueError(f"channels must be positive, got in {in_channels}, out {out_channels}")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_size = triple(kernel_size, "kernel_size")
        # spconv 2.x layout, so spconv checkpoints load as they are
        self.weight = nn.Parameter(torch.empty(out_channels, *self.kernel_size, in_channels))
        self.bias = nn.Parameter(torch.empty(out_channels)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # as nn.Conv3d: kaiming-uniform(a=sqrt(5)) over fan_in = Cin * kx * ky * kz
        fan_in = self.in_channels * math.prod(self.kernel_size)
        bound = 1.0 / math.sqrt(fan_in)
        nn.init.uniform_(self.weight, -bound, bound)
        if self.bias is not None:
            nn.init.uniform_(self.bias, -bound, bound)

    def _check_input(self, x: SparseTensor) -> None:
        if not isinstance(x, SparseTensor):
            raise TypeError(f"{type(self).__name__} expects a SparseTensor, got {type(x).__name__}")
        if x.features.shape[1] != self.in_channels:
            raise ValueError(f"{type(self).__name__}: input has {x.features.shape[1]} channels, "
                             f"the layer expects in_channels = {self.in_channels}")


class SubMConv3d(_SparseConvBase):
    """Submanifold conv: outputs exactly at the input sites. Odd ``kernel_size`` (int or 3-tuple,
    anisotropic allowed, e.g. ``(1, 1, 3)``). ``SparseTensor [N, Cin] -> [N, Cout]``."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: IntOr3, dilation: IntOr3 = 1,
                 bias: bool = True, indice_key: str | None = None):
        super().__init__(in_channels, out_channels, kernel_size, bias)
        if any(k % 2 == 0 for k in self.kernel_size):
            raise ValueError(f"SubMConv3d needs an odd kernel_size, got {self.kernel_size}")
        self.dilation = triple(dilation, "dilation")
        self.indice_key = indice_key

    def forward(self, x: SparseTensor) -> SparseTensor:
        self._check_input(x)
        return F.sparse_conv(x, self.weight, self.bias, self.kernel_size, dilation=self.dilation, subm=True,
                             indice_key=self.indice_key)

    def extra_repr(self) -> str:
        return (f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
                f"dilation={self.dilation}, bias={self.bias is not None}, indice_key={self.indice_key!r}")


class SparseConv3d(_SparseConvBase):
    """Generalized sparse conv: output sites are the sites of the dense ``conv3d`` output grid whose
    receptive field holds an active input; output spatial shape as ``torch.nn.functional.conv3d``."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: IntOr3, stride: IntOr3 = 1,
                 padding: IntOr3 = 0, dilation: IntOr3 = 1, bias: bool = True, indice_key: str | None = None):
        super().__init__(in_channels, out_channels, kernel_size, bias)
        self.stride = triple(stride, "stride")
        self.padding = triple(padding, "padding")
        self.dilation = triple(dilation, "dilation")
        self.indice_key = indice_key

    def forward(self, x: SparseTensor) -> SparseTensor:
        self._check_input(x)
        return F.sparse_conv(x, self.weight, self.bias, self.kernel_size, self.stride, self.padding,
                             self.dilation, subm=False, indice_key=self.indice_key)

    def extra_repr(self) -> str:
        return (f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, stride={self.stride}, "
                f"padding={self.padding}, dilation={self.dilation}, bias={self.bias is not None}, "
                f"indice_key={self.indice_key!r}")


class SparseInverseConv3d(_SparseConvBase):
    """Inverse of the ``SparseConv3d`` with the same ``indice_key``: restores its input sites, as
    ``conv_transpose3d`` with that conv's stride/padding/dilation evaluated at those sites."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: IntOr3, indice_key: str,
                 bias: bool = True):
        super().__init__(in_channels, out_channels, kernel_size, bias)
        if not indice_key:
            raise ValueError("SparseInverseConv3d needs the indice_key of the conv it inverts")
        self.indice_key = indice_key

    def forward(self, x: SparseTensor) -> SparseTensor:
        self._check_input(x)
        return F.sparse_inverse_conv(x, self.weight, self.bias, self.kernel_size, self.indice_key)

    def extra_repr(self) -> str:
        return (f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
                f"bias={self.bias is not None}, indice_key={self.indice_key!r}")
