"""ME's convolutions (``MinkowskiConvolution``): generalized sparse conv, transposed conv and the
generative transposed conv, with ME's parameters (``kernel [K, Cin, Cout]`` in ME's offset order,
``[Cin, Cout]`` for a one-offset stride-1 kernel; ``bias [1, Cout]``), initialisation and output
maps, computing with sgn.sparse's ``conv_with_map``.

Output maps (ME's): a conv lands on ``stride(input, s)`` (its input's map when ``s == 1``); a
transposed conv on the existing map ``(ts / s, "")`` (the finer map a strided conv came from), a
generative one (``expand_coordinates``) on a new map of every coordinate its kernel reaches.
Output row ``u`` sums ``x[u + offset_k] @ kernel[k]`` over the offsets whose input exists (a
transposed conv: the transpose of the strided conv from its output map to its input map).
"""

from __future__ import annotations

import math
from typing import Union

import torch
from torch.nn import Parameter

from sgn.compat.MinkowskiEngine.common import MinkowskiModuleBase
from sgn.compat.MinkowskiEngine.constants import ConvolutionMode, RegionType
from sgn.compat.MinkowskiEngine.coordinate_manager import CoordinateManager
from sgn.compat.MinkowskiEngine.coordinate_map_key import CoordinateMapKey
from sgn.compat.MinkowskiEngine.errors import require
from sgn.compat.MinkowskiEngine.kernel_generator import KernelGenerator
from sgn.compat.MinkowskiEngine.sparse_tensor import SparseTensor, _get_coordinate_map_key
from sgn.sparse.conv import conv_with_map


def output_tensor_stride(tensor_stride, kernel_stride, is_transpose: bool) -> list[int]:
    """``ts * s`` (conv) or ``ts / s`` (transposed; ``ts`` must be a multiple of ``s``)."""
    if not is_transpose:
        return [t * s for t, s in zip(tensor_stride, kernel_stride)]
    require(all(t % s == 0 for t, s in zip(tensor_stride, kernel_stride)),
            f"Invalid up stride on tensor stride: {list(tensor_stride)} kernel stride: {list(kernel_stride)}")
    return [t // s for t, s in zip(tensor_stride, kernel_stride)]


def resolve_output_key(manager: CoordinateManager, kg: KernelGenerator, in_key: CoordinateMapKey,
                       out_key: CoordinateMapKey, is_transpose: bool) -> CoordinateMapKey:
    """Sets an unset ``out_key`` to the map a conv / transposed conv / pool lands on (ME's rules)."""
    if out_key.is_key_set():
        require(manager.exists(out_key), f"the output coordinate map {out_key!r} is not in the input's manager")
        return out_key
    in_ts = manager.map(in_key).tensor_stride
    out_ts = output_tensor_stride(in_ts, kg.kernel_stride, is_transpose)
    if is_transpose:
        key = manager.stride_region(in_key, kg.offsets(out_ts), out_ts, kg.expand_coordinates, is_transpose=True)
    elif kg.expand_coordinates:
        key = manager.stride_region(in_key, kg.offsets(in_ts), out_ts, True, is_transpose=False)
    else:
        key = manager.stride(in_key, kg.kernel_stride)
    out_key.set_key(key.value)
    return out_key


def convolve(features: torch.Tensor, kernel: torch.Tensor, kg: KernelGenerator, in_key: CoordinateMapKey,
             out_key: CoordinateMapKey, manager: CoordinateManager, is_transpose: bool,
             bias: torch.Tensor | None = None) -> torch.Tensor:
    """``features [N_in, Cin]`` through ``kernel [K, Cin, Cout]`` -> ``[N_out, Cout]`` on ``out_key``'s
    map (set when unset)."""
    out_key = resolve_output_key(manager, kg, in_key, out_key, is_transpose)
    kmap = manager.conv_kernel_map(in_key, out_key, kg.kernel_size, kg.kernel_stride, kg.kernel_dilation,
                                   kg.region_type, is_transpose)
    return conv_with_map(features, kernel, None if bias is None else bias.reshape(-1), kmap)


class MinkowskiConvolutionFunction:
    """``apply(input_features, kernel_weights, kernel_generator, convolution_mode, in_coordinate_map_key,
    out_coordinate_map_key=None, coordinate_manager=None)``: the conv's output features (an unset
    output key is set to the output map)."""

    is_transpose = False

    @classmethod
    def apply(cls, input_features, kernel_weights, kernel_generator, convolution_mode, in_coordinate_map_key,
              out_coordinate_map_key=None, coordinate_manager=None):
        if out_coordinate_map_key is None:
            out_coordinate_map_key = CoordinateMapKey(in_coordinate_map_key.get_coordinate_size())
        return convolve(input_features, kernel_weights, kernel_generator, in_coordinate_map_key,
                        out_coordinate_map_key, coordinate_manager, cls.is_transpose)


class MinkowskiConvolutionTransposeFunction(MinkowskiConvolutionFunction):
    is_transpose = True


class MinkowskiConvolutionBase(MinkowskiModuleBase):
    """The conv layers' shared class: ``kernel`` ``[K, in, out]`` (``[in, out]`` for one offset and
    stride 1, applied as ``F @ kernel`` on the input's map) and ``bias`` ``[1, out]``."""

    def __init__(self, in_channels, out_channels, kernel_size=-1, stride=1, dilation=1, bias=False,
                 kernel_generator=None, is_transpose=False, expand_coordinates=False,
                 convolution_mode=ConvolutionMode.DEFAULT, dimension=-1):
        super().__init__()
        require(dimension is not None and dimension > 0,
                f"Invalid dimension. Please provide a valid dimension argument. dimension={dimension}")
        if kernel_generator is None:
            kernel_generator = KernelGenerator(kernel_size=kernel_size, stride=stride, dilation=dilation,
                                               expand_coordinates=expand_coordinates, dimension=dimension)
        else:
            kernel_generator.expand_coordinates = expand_coordinates
        self.is_transpose = is_transpose
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_generator = kernel_generator
        self.dimension = dimension
        self.use_mm = kernel_generator.kernel_volume == 1 and kernel_generator.requires_strided_coordinates
        shape = (in_channels, out_channels) if self.use_mm else (kernel_generator.kernel_volume, in_channels,
                                                                  out_channels)
        self.kernel = Parameter(torch.empty(*shape))
        self.bias = Parameter(torch.empty(1, out_channels)) if bias else None
        self.convolution_mode = convolution_mode  # accepted; sgn picks its own kernels
        self.conv = MinkowskiConvolutionTransposeFunction() if is_transpose else MinkowskiConvolutionFunction()

    def forward(self, input: SparseTensor,
                coordinates: Union[torch.Tensor, CoordinateMapKey, SparseTensor] = None) -> SparseTensor:
        """input ``[N_in, in]`` -> ``[N_out, out]`` on the output map (or on ``coordinates``: an
        IntTensor ``[M, 1 + D]``, a key or a sparse tensor of the same manager)."""
        require(isinstance(input, SparseTensor), f"{type(self).__name__} expects a SparseTensor, got "
                                                 f"{type(input).__name__}")
        require(input.D == self.dimension, f"{type(self).__name__} is {self.dimension}D but the input is {input.D}D")
        require(input.F.shape[1] == self.in_channels,
                f"{type(self).__name__}: the input has {input.F.shape[1]} channels, the layer expects "
                f"{self.in_channels}")
        require(input.F.device == self.kernel.device,
                f"{type(self).__name__}: the input is on {input.F.device} but the kernel on {self.kernel.device}")
        manager = input.coordinate_manager
        if self.use_mm:
            out_key = input.coordinate_map_key
            outfeat = input.F.mm(self.kernel)
            if self.bias is not None:
                outfeat = outfeat + self.bias
        else:
            kg = self.kernel_generator
            # a coordinate tensor lands at this layer's output tensor stride (ME inserts it at the
            # tensor stride ``expand_coordinates``, i.e. 0 or 1: an argument slip)
            out_ts = output_tensor_stride(input.tensor_stride, kg.kernel_stride, self.is_transpose)
            out_key = _get_coordinate_map_key(input, coordinates, out_ts)
            outfeat = convolve(input.F, self.kernel, kg, input.coordinate_map_key, out_key, manager,
                               self.is_transpose, self.bias)
        return SparseTensor._on_map(outfeat, out_key, manager)

    def reset_parameters(self, is_transpose: bool = False) -> None:
        """ME's: ``U(-1/sqrt(n), 1/sqrt(n))``, ``n = (out if transposed else in) * K``."""
        with torch.no_grad():
            n = (self.out_channels if is_transpose else self.in_channels) * self.kernel_generator.kernel_volume
            stdv = 1.0 / math.sqrt(n)
            self.kernel.data.uniform_(-stdv, stdv)
            if self.bias is not None:
                self.bias.data.uniform_(-stdv, stdv)

    def __repr__(self) -> str:
        kg = self.kernel_generator
        s = f"(in={self.in_channels}, out={self.out_channels}, "
        if kg.region_type == RegionType.CUSTOM:
            s += f"region_type={kg.region_type}, kernel_volume={kg.kernel_volume}, "
        else:
            s += f"kernel_size={kg.kernel_size}, "
        s += f"stride={kg.kernel_stride}, dilation={kg.kernel_dilation})"
        return type(self).__name__ + s


class MinkowskiConvolution(MinkowskiConvolutionBase):
    """``MinkowskiConvolution(in_channels, out_channels, kernel_size=-1, stride=1, dilation=1,
    bias=False, kernel_generator=None, expand_coordinates=False, convolution_mode=DEFAULT,
    dimension=None)``: output row ``u`` (on ``stride(input, stride)``) is ``sum_k x[u + o_k] @
    kernel[k]``, offsets ``o_k`` centred for odd sizes and ``[0, k)`` for even ones, at the input's
    tensor stride times ``dilation``."""

    def __init__(self, in_channels, out_channels, kernel_size=-1, stride=1, dilation=1, bias=False,
                 kernel_generator=None, expand_coordinates=False, convolution_mode=ConvolutionMode.DEFAULT,
                 dimension=None):
        super().__init__(in_channels, out_channels, kernel_size, stride, dilation, bias, kernel_generator,
                         is_transpose=False, expand_coordinates=expand_coordinates,
                         convolution_mode=convolution_mode, dimension=dimension)
        self.reset_parameters()


class MinkowskiConvolutionTranspose(MinkowskiConvolutionBase):
    """``MinkowskiConvolutionTranspose(in, out, kernel_size=-1, stride=1, dilation=1, bias=False,
    kernel_generator=None, expand_coordinates=False, convolution_mode=DEFAULT, dimension=None)``:
    the transpose of the strided conv from the output map (``(ts / stride, "")``, which must exist
    unless ``expand_coordinates``) to the input's."""

    def __init__(self, in_channels, out_channels, kernel_size=-1, stride=1, dilation=1, bias=False,
                 kernel_generator=None, expand_coordinates=False, convolution_mode=ConvolutionMode.DEFAULT,
                 dimension=None):
        if kernel_generator is None:
            kernel_generator = KernelGenerator(kernel_size=kernel_size, stride=stride, dilation=dilation,
                                               dimension=dimension)
        super().__init__(in_channels, out_channels, kernel_size, stride, dilation, bias, kernel_generator,
                         is_transpose=True, expand_coordinates=expand_coordinates,
                         convolution_mode=convolution_mode, dimension=dimension)
        self.reset_parameters(True)


class MinkowskiGenerativeConvolutionTranspose(MinkowskiConvolutionBase):
    """``MinkowskiGenerativeConvolutionTranspose(in, out, kernel_size=-1, stride=1, dilation=1,
    bias=False, kernel_generator=None, convolution_mode=DEFAULT, dimension=None)``: a transposed
    conv onto a new map of every coordinate ``u + o_k`` its input rows reach."""

    def __init__(self, in_channels, out_channels, kernel_size=-1, stride=1, dilation=1, bias=False,
                 kernel_generator=None, convolution_mode=ConvolutionMode.DEFAULT, dimension=None):
        if kernel_generator is None:
            kernel_generator = KernelGenerator(kernel_size=kernel_size, stride=stride, dilation=dilation,
                                               expand_coordinates=True, dimension=dimension)
        else:
            kernel_generator.expand_coordinates = True
        super().__init__(in_channels, out_channels, kernel_size, stride, dilation, bias, kernel_generator,
                         is_transpose=True, expand_coordinates=True, convolution_mode=convolution_mode,
                         dimension=dimension)
        self.reset_parameters(True)
