"""``MinkowskiChannelwiseConvolution``: a depthwise conv, ``out[u] = sum_k x[u + o_k] * kernel[k]``
(element-wise per channel), ``kernel [K, C]``, ``bias [1, C]``, on ``stride(input, s)``."""

from __future__ import annotations

import math
from typing import Union

import torch
from torch.nn import Parameter

from sgn.compat.MinkowskiEngine.common import MinkowskiModuleBase
from sgn.compat.MinkowskiEngine.constants import RegionType
from sgn.compat.MinkowskiEngine.coordinate_map_key import CoordinateMapKey
from sgn.compat.MinkowskiEngine.errors import require, unsupported
from sgn.compat.MinkowskiEngine.kernel_generator import KernelGenerator
from sgn.compat.MinkowskiEngine.sparse_tensor import SparseTensor


class MinkowskiChannelwiseConvolution(MinkowskiModuleBase):
    """``MinkowskiChannelwiseConvolution(in_channels, kernel_size=-1, stride=1, dilation=1, bias=False,
    kernel_generator=None, dimension=-1)``."""

    def __init__(self, in_channels, kernel_size=-1, stride=1, dilation=1, bias=False, kernel_generator=None,
                 dimension=-1):
        super().__init__()
        require(dimension is not None and dimension > 0,
                f"Invalid dimension. Please provide a valid dimension argument. dimension={dimension}")
        if kernel_generator is None:
            kernel_generator = KernelGenerator(kernel_size=kernel_size, stride=stride, dilation=dilation,
                                               dimension=dimension)
        self.kernel_generator = kernel_generator
        self.in_channels = in_channels
        self.dimension = dimension
        self.kernel_shape = (kernel_generator.kernel_volume, in_channels)
        self.kernel = Parameter(torch.empty(*self.kernel_shape))
        self.bias = Parameter(torch.empty(1, in_channels)) if bias else None
        self.reset_parameters()

    def forward(self, input: SparseTensor, coords: Union[torch.IntTensor, CoordinateMapKey, SparseTensor] = None
                ) -> SparseTensor:
        """input ``[N_in, C]`` -> ``[N_out, C]``."""
        require(isinstance(input, SparseTensor), f"{type(self).__name__} expects a SparseTensor")
        require(input.D == self.dimension, f"{type(self).__name__} is {self.dimension}D but the input is {input.D}D")
        require(self.in_channels == input.shape[1], f"Channel size mismatch {self.in_channels} != {input.shape[1]}")
        if coords is not None:
            raise unsupported("MinkowskiChannelwiseConvolution onto given coordinates (ME ignores them too)")
        kg = self.kernel_generator
        cm = input.coordinate_manager
        in_key = input.coordinate_map_key
        out_key = cm.stride(in_key, kg.kernel_stride)
        kmap = cm.region_kernel_map(in_key, out_key, kg.kernel_size, kg.kernel_stride, kg.kernel_dilation,
                                    kg.region_type)
        nbr = kmap.nbr.long()
        out = input.F.new_zeros((nbr.shape[0], self.in_channels))
        for k in range(nbr.shape[1]):
            rows = (nbr[:, k] >= 0).nonzero().squeeze(1)
            if rows.numel():
                out = out.index_add(0, rows, input.F[nbr[rows, k]] * self.kernel[k])
        if self.bias is not None:
            out = out + self.bias
        return SparseTensor._on_map(out, out_key, cm)

    def reset_parameters(self, is_transpose: bool = False) -> None:
        with torch.no_grad():
            stdv = 1.0 / math.sqrt(self.in_channels * self.kernel_generator.kernel_volume)
            self.kernel.data.uniform_(-stdv, stdv)
            if self.bias is not None:
                self.bias.data.uniform_(-stdv, stdv)

    def __repr__(self) -> str:
        kg = self.kernel_generator
        s = f"(in={self.in_channels}, region_type={kg.region_type}, "
        s += (f"kernel_volume={kg.kernel_volume}, " if kg.region_type == RegionType.CUSTOM
              else f"kernel_size={kg.kernel_size}, ")
        return type(self).__name__ + s + f"stride={kg.kernel_stride}, dilation={kg.kernel_dilation})"
