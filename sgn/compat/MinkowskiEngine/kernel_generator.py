"""Kernel shapes as ME defines them (``MinkowskiKernelGenerator``): the offsets of a kernel region
and their order, which is the order of the rows of a conv's ``kernel [K, Cin, Cout]``.

Hypercube: offset ``k`` has index ``k % k0`` along the first axis, ``(k // k0) % k1`` along the
second, ... (the first axis fastest); along an axis of odd size ``s`` the index ``i`` is the
offset ``(i - s // 2) * dilation * tensor_stride``, of even size ``i * dilation * tensor_stride``
(``[0, s)``, not centred). Hypercross (odd sizes): offset 0 is the centre, then for each axis
in turn its ``s - 1`` offsets ``+1, .., +r, -r, .., -1`` (``r = (s - 1) / 2``), times dilation and
tensor stride. ``tensor_stride`` is the input map's for a conv and the output map's for a
transposed conv: offsets are at the finer map's spacing.
"""

from __future__ import annotations

import math
from collections import namedtuple
from functools import lru_cache

import torch

from sgn.compat.MinkowskiEngine.common import convert_to_int_list
from sgn.compat.MinkowskiEngine.constants import RegionType
from sgn.compat.MinkowskiEngine.errors import require, unsupported


def _check_region(region_type, kernel_size, region_offset, axis_types) -> RegionType:
    region_type = RegionType(int(region_type))
    if region_type == RegionType.CUSTOM or (region_offset is not None and torch.as_tensor(region_offset).numel()):
        raise unsupported("RegionType.CUSTOM kernels (region_offsets; ME 0.5.4's CPU kernel map refuses them "
                          "too: 'Not implemented yet')")
    if axis_types is not None:
        raise unsupported("axis_types (per-axis HYBRID kernels; ME 0.5.4 has no RegionType.HYBRID)")
    require(all(k > 0 for k in kernel_size), f"kernel_size must be positive, got {list(kernel_size)}")
    if region_type == RegionType.HYPER_CROSS:
        require(all(k % 2 == 1 for k in kernel_size),
                f"kernel_size must be odd for region_type HYPER_CROSS, got {list(kernel_size)}")
    return region_type


def get_kernel_volume(region_type, kernel_size, region_offset, axis_types, dimension) -> int:
    """The number of offsets ``K`` of a kernel."""
    region_type = _check_region(region_type, kernel_size, region_offset, axis_types)
    if region_type == RegionType.HYPER_CUBE:
        return math.prod(int(k) for k in kernel_size)
    return sum(int(k) - 1 for k in kernel_size) + 1


def convert_region_type(region_type, tensor_stride, kernel_size, up_stride, dilation, region_offset, axis_types,
                        dimension, center: bool = True):
    """ME's ``(region_type, region_offset, kernel_volume)`` of a kernel (hypercube and hypercross
    keep their type and an empty offset tensor)."""
    volume = get_kernel_volume(region_type, list(kernel_size), region_offset, axis_types, dimension)
    return RegionType(int(region_type)), torch.IntTensor(), volume


@lru_cache(maxsize=1024)
def _offsets(region_type: int, kernel_size: tuple, step: tuple) -> torch.Tensor:
    d = len(kernel_size)
    if region_type == RegionType.HYPER_CUBE:
        axes = []
        for s, st in zip(kernel_size, step):
            i = torch.arange(s)
            axes.append((i if s % 2 == 0 else i - s // 2) * st)
        # the first axis fastest: meshgrid over the reversed axes, then flip the columns back
        grid = torch.meshgrid(*axes[::-1], indexing="ij")
        return torch.stack([g.reshape(-1) for g in grid[::-1]], 1)
    rows = [[0] * d]
    for a, (s, st) in enumerate(zip(kernel_size, step)):
        r = (s - 1) // 2
        for ind in range(s - 1):
            row = [0] * d
            row[a] = (ind + 1 if ind < r else ind - 2 * r) * st
            rows.append(row)
    return torch.tensor(rows, dtype=torch.long).view(-1, d)


def region_offsets(region_type, kernel_size, dilation, tensor_stride) -> torch.Tensor:
    """``[K, D]`` int64 offsets of a hypercube / hypercross kernel in ME's order (module docstring),
    at ``dilation * tensor_stride`` spacing."""
    step = tuple(int(d) * int(t) for d, t in zip(dilation, tensor_stride))
    return _offsets(int(region_type), tuple(int(k) for k in kernel_size), step)


class KernelGenerator:
    """A kernel's size, stride, dilation and region (``hypercube`` / ``hypercross``), per axis."""

    __slots__ = ("cache", "kernel_size", "kernel_stride", "kernel_dilation", "region_type", "region_offsets",
                 "axis_types", "dimension", "kernel_volume", "requires_strided_coordinates", "expand_coordinates")

    def __init__(self, kernel_size=-1, stride=1, dilation=1, is_transpose: bool = False,
                 region_type: RegionType = RegionType.HYPER_CUBE, region_offsets: torch.Tensor = None,
                 expand_coordinates: bool = False, axis_types=None, dimension=-1):
        require(dimension is not None and dimension > 0,
                f"Invalid dimension. Please provide a valid dimension argument. dimension={dimension}")
        self.cache = {}
        self.kernel_size = convert_to_int_list(kernel_size, dimension)
        self.kernel_stride = convert_to_int_list(stride, dimension)
        self.kernel_dilation = convert_to_int_list(dilation, dimension)
        require(all(s > 0 for s in self.kernel_stride), f"stride must be positive, got {self.kernel_stride}")
        require(all(d > 0 for d in self.kernel_dilation), f"dilation must be positive, got {self.kernel_dilation}")
        self.region_type = RegionType(int(region_type))
        self.region_offsets = torch.IntTensor() if region_offsets is None else region_offsets
        self.axis_types = axis_types
        self.dimension = dimension
        self.kernel_volume = get_kernel_volume(self.region_type, self.kernel_size, region_offsets, axis_types,
                                               dimension)
        # ME's name: True when every stride is 1
        self.requires_strided_coordinates = all(s == 1 for s in self.kernel_stride)
        self.expand_coordinates = expand_coordinates

    def get_kernel(self, tensor_stride, is_transpose):
        """``(region_type, region_offset, kernel_volume)`` at ``tensor_stride``."""
        require(len(tensor_stride) == self.dimension, f"tensor_stride must have {self.dimension} entries")
        key = tuple(tensor_stride)
        if key not in self.cache:
            self.cache[key] = convert_region_type(self.region_type, tensor_stride, self.kernel_size,
                                                  self.kernel_stride, self.kernel_dilation, None, None,
                                                  self.dimension)
        return self.cache[key]

    def offsets(self, tensor_stride) -> torch.Tensor:
        """``[K, D]`` int64: this kernel's offsets at ``tensor_stride`` (sgn's helper)."""
        return region_offsets(self.region_type, self.kernel_size, self.kernel_dilation, tensor_stride)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(kernel_size={self.kernel_size}, kernel_stride={self.kernel_stride}, "
                f"kernel_dilation={self.kernel_dilation}, region_type={self.region_type}, "
                f"expand_coordinates={self.expand_coordinates}, dimension={self.dimension})")


class KernelRegion(namedtuple("KernelRegion", ("kernel_size", "kernel_stride", "kernel_dilation", "region_type",
                                               "offset", "D"))):
    """ME's named tuple of a kernel's arguments."""

    __slots__ = ()

    def __new__(cls, kernel_size, kernel_stride, kernel_dilation, region_type, offset, dimension):
        return super().__new__(cls, convert_to_int_list(kernel_size, dimension),
                               convert_to_int_list(kernel_stride, dimension),
                               convert_to_int_list(kernel_dilation, dimension), region_type, offset, dimension)

    def __str__(self) -> str:
        return f"kernel_size:{self.kernel_size}, kernel_stride:{self.kernel_stride}, region_type:{self.region_type}"
