"""ME's pooling (``MinkowskiPooling``): local sum / average / max pooling, pooling transpose
(unpooling) and global pooling, over sgn.sparse's ``map_pool`` and scatter reductions.

A pool lands on ``stride(input, s)``. When its kernel size equals its stride each input row goes
to the cell ``floor(c / ts') * ts'`` it falls in (ME's stride map); otherwise an output row pools
the inputs at its coordinates plus the kernel's offsets (centred for odd sizes), as a conv reads
them. Average pooling divides by the number of inputs present. Pooling transpose sums the input
rows that reach each output row (a kernel equal to its stride: each row copies its cell's).
Global pooling reduces each batch item to one row of the origin map ``(b, 0, .., 0)``.
"""

from __future__ import annotations

from typing import Union

import torch

from sgn.compat.MinkowskiEngine.common import MinkowskiModuleBase
from sgn.compat.MinkowskiEngine.constants import PoolingMode, pooling_reduction
from sgn.compat.MinkowskiEngine.convolution import output_tensor_stride, resolve_output_key
from sgn.compat.MinkowskiEngine.coordinate_manager import CoordinateManager
from sgn.compat.MinkowskiEngine.coordinate_map_key import CoordinateMapKey
from sgn.compat.MinkowskiEngine.errors import require
from sgn.compat.MinkowskiEngine.kernel_generator import KernelGenerator
from sgn.compat.MinkowskiEngine.sparse_tensor import SparseTensor, _get_coordinate_map_key
from sgn.sparse.pool import map_pool
from sgn.sparse.scatter import scatter_max, scatter_mean, scatter_sum

_SCATTER = {"sum": scatter_sum, "avg": scatter_mean}


def scatter_reduce(features: torch.Tensor, index: torch.Tensor, n: int, reduction: str) -> torch.Tensor:
    """Rows of ``features [N, C]`` reduced into ``n`` rows by ``index [N]`` (empty rows: 0)."""
    if reduction == "max":
        return scatter_max(features, index, n)[0]
    return _SCATTER[reduction](features, index, n)


def local_pool(features: torch.Tensor, reduction: str, kg: KernelGenerator, in_key: CoordinateMapKey,
               out_key: CoordinateMapKey, manager: CoordinateManager, is_transpose: bool) -> torch.Tensor:
    """``features [N_in, C]`` pooled (``"sum"``, ``"avg"``, ``"max"``) onto ``out_key``'s map (set
    when unset) -> ``[N_out, C]``; a transposed pool always sums."""
    out_key = resolve_output_key(manager, kg, in_key, out_key, is_transpose)
    n_out = manager.size(out_key)
    if kg.kernel_size == kg.kernel_stride:
        if not is_transpose:
            return scatter_reduce(features, manager.stride_index(in_key, out_key), n_out, reduction)
        # each output row copies its cell's row of the input map (many rows read one: a gather,
        # not a kernel map, whose offsets each read an input once)
        return features.index_select(0, manager.stride_index(out_key, in_key))
    kmap = manager.conv_kernel_map(in_key, out_key, kg.kernel_size, kg.kernel_stride, kg.kernel_dilation,
                                   kg.region_type, is_transpose)
    return map_pool(features, kmap, "sum" if is_transpose else reduction)


class MinkowskiLocalPoolingFunction:
    """``apply(input_features, pooling_mode, kernel_generator, in_coordinate_map_key,
    out_coordinate_map_key=None, coordinate_manager=None)``."""

    is_transpose = False

    @classmethod
    def apply(cls, input_features, pooling_mode, kernel_generator, in_coordinate_map_key,
              out_coordinate_map_key=None, coordinate_manager=None):
        if out_coordinate_map_key is None:
            out_coordinate_map_key = CoordinateMapKey(in_coordinate_map_key.get_coordinate_size())
        return local_pool(input_features, pooling_reduction(pooling_mode), kernel_generator, in_coordinate_map_key,
                          out_coordinate_map_key, coordinate_manager, cls.is_transpose)


class MinkowskiLocalPoolingTransposeFunction(MinkowskiLocalPoolingFunction):
    is_transpose = True


class MinkowskiPoolingBase(MinkowskiModuleBase):
    def __init__(self, kernel_size, stride=1, dilation=1, kernel_generator=None, is_transpose=False,
                 pooling_mode=PoolingMode.LOCAL_AVG_POOLING, dimension=-1):
        super().__init__()
        require(dimension is not None and dimension > 0,
                f"Invalid dimension. Please provide a valid dimension argument. dimension={dimension}")
        if kernel_generator is None:
            kernel_generator = KernelGenerator(kernel_size=kernel_size, stride=stride, dilation=dilation,
                                               dimension=dimension)
        self.is_transpose = is_transpose
        self.kernel_generator = kernel_generator
        self.pooling_mode = pooling_mode
        self.dimension = dimension
        self.pooling = (MinkowskiLocalPoolingTransposeFunction() if is_transpose
                        else MinkowskiLocalPoolingFunction())

    def forward(self, input: SparseTensor,
                coordinates: Union[torch.IntTensor, CoordinateMapKey, SparseTensor] = None) -> SparseTensor:
        """input ``[N_in, C]`` -> ``[N_out, C]`` on the output map (or on ``coordinates``)."""
        require(isinstance(input, SparseTensor), f"{type(self).__name__} expects a SparseTensor, got "
                                                 f"{type(input).__name__}")
        require(input.D == self.dimension, f"{type(self).__name__} is {self.dimension}D but the input is {input.D}D")
        kg = self.kernel_generator
        out_key = _get_coordinate_map_key(input, coordinates,
                                          output_tensor_stride(input.tensor_stride, kg.kernel_stride,
                                                               self.is_transpose))
        out = local_pool(input.F, pooling_reduction(self.pooling_mode), kg, input.coordinate_map_key, out_key,
                         input.coordinate_manager, self.is_transpose)
        return SparseTensor._on_map(out, out_key, input.coordinate_manager)

    def __repr__(self) -> str:
        kg = self.kernel_generator
        return (type(self).__name__ + f"(kernel_size={kg.kernel_size}, stride={kg.kernel_stride}, "
                                      f"dilation={kg.kernel_dilation})")


class MinkowskiAvgPooling(MinkowskiPoolingBase):
    """``MinkowskiAvgPooling(kernel_size=-1, stride=1, dilation=1, kernel_generator=None,
    dimension=None)``: the mean of the inputs present in each output's window."""

    def __init__(self, kernel_size=-1, stride=1, dilation=1, kernel_generator=None, dimension=None):
        super().__init__(kernel_size, stride, dilation, kernel_generator, False, PoolingMode.LOCAL_AVG_POOLING,
                         dimension)


class MinkowskiSumPooling(MinkowskiPoolingBase):
    """``MinkowskiSumPooling(kernel_size, stride=1, dilation=1, kernel_generator=None, dimension=None)``."""

    def __init__(self, kernel_size, stride=1, dilation=1, kernel_generator=None, dimension=None):
        super().__init__(kernel_size, stride, dilation, kernel_generator, False, PoolingMode.LOCAL_SUM_POOLING,
                         dimension)


class MinkowskiMaxPooling(MinkowskiPoolingBase):
    """``MinkowskiMaxPooling(kernel_size, stride=1, dilation=1, kernel_generator=None, dimension=None)``:
    the channel-wise max of the inputs present (0 for an output whose window holds none; ME leaves
    ``-FLT_MAX`` there)."""

    def __init__(self, kernel_size, stride=1, dilation=1, kernel_generator=None, dimension=None):
        super().__init__(kernel_size, stride, dilation, kernel_generator, False, PoolingMode.LOCAL_MAX_POOLING,
                         dimension)


class MinkowskiPoolingTranspose(MinkowskiPoolingBase):
    """``MinkowskiPoolingTranspose(kernel_size, stride, dilation=1, kernel_generator=None,
    expand_coordinates=False, dimension=None)``: unpooling onto the finer map (each output row the
    sum of the input rows whose kernel reaches it)."""

    def __init__(self, kernel_size, stride, dilation=1, kernel_generator=None, expand_coordinates=False,
                 dimension=None):
        if kernel_generator is None:
            kernel_generator = KernelGenerator(kernel_size=kernel_size, stride=stride, dilation=dilation,
                                               expand_coordinates=expand_coordinates, dimension=dimension)
        super().__init__(kernel_size, stride, dilation, kernel_generator, True, dimension=dimension)


def global_pool(input, reduction: str) -> tuple[torch.Tensor, CoordinateMapKey]:
    """Each batch item's rows reduced to its row of the origin map: ``([B, C], origin key)``."""
    from sgn.compat.MinkowskiEngine.tensor_field import TensorField

    manager = input.coordinate_manager
    field = isinstance(input, TensorField)
    key = input.coordinate_field_map_key if field else input.coordinate_map_key
    index = manager.origin_rows(key, field=field)
    origin = manager.origin()
    return scatter_reduce(input.F, index, manager.size(origin), reduction), origin


class MinkowskiGlobalPoolingFunction:
    """``apply(input_features, pooling_mode, in_coordinate_map_key, out_coordinate_map_key=None,
    coordinate_manager=None)``."""

    @staticmethod
    def apply(input_features, pooling_mode, in_coordinate_map_key, out_coordinate_map_key=None,
              coordinate_manager=None):
        x = SparseTensor._on_map(input_features, in_coordinate_map_key, coordinate_manager)
        out, origin = global_pool(x, pooling_reduction(pooling_mode))
        if out_coordinate_map_key is not None and not out_coordinate_map_key.is_key_set():
            out_coordinate_map_key.set_key(origin.value)
        return out


class MinkowskiGlobalPooling(MinkowskiModuleBase):
    """``MinkowskiGlobalPooling(mode=PoolingMode.GLOBAL_AVG_POOLING_PYTORCH_INDEX)``: one row per batch
    item, at ``(b, 0, .., 0)``, in batch order (the modes' variants give the same values)."""

    def __init__(self, mode: PoolingMode = PoolingMode.GLOBAL_AVG_POOLING_PYTORCH_INDEX):
        super().__init__()
        require(isinstance(mode, PoolingMode), f"Mode must be an instance of PoolingMode. mode={mode}")
        self.pooling_mode = mode

    def forward(self, input, coordinates: Union[torch.IntTensor, CoordinateMapKey, SparseTensor] = None
                ) -> SparseTensor:
        """input ``[N, C]`` -> ``[B, C]``."""
        from sgn.compat.MinkowskiEngine.tensor_field import TensorField

        require(isinstance(input, (SparseTensor, TensorField)),
                f"{type(self).__name__} expects a SparseTensor, got {type(input).__name__}")
        if coordinates is not None:
            from sgn.compat.MinkowskiEngine.errors import unsupported
            raise unsupported("global pooling onto given coordinates (ME's origin map only)")
        out, origin = global_pool(input, pooling_reduction(self.pooling_mode))
        return SparseTensor._on_map(out, origin, input.coordinate_manager)

    def __repr__(self) -> str:
        return type(self).__name__ + f"(mode={self.pooling_mode!s})"


class MinkowskiGlobalSumPooling(MinkowskiGlobalPooling):
    def __init__(self, mode=PoolingMode.GLOBAL_SUM_POOLING_PYTORCH_INDEX):
        super().__init__(mode=mode)


class MinkowskiGlobalAvgPooling(MinkowskiGlobalPooling):
    def __init__(self, mode=PoolingMode.GLOBAL_AVG_POOLING_PYTORCH_INDEX):
        super().__init__(mode=mode)


class MinkowskiGlobalMaxPooling(MinkowskiGlobalPooling):
    """The channel-wise max per batch item (a SparseTensor or a TensorField)."""

    def __init__(self, mode=PoolingMode.GLOBAL_MAX_POOLING_PYTORCH_INDEX):
        super().__init__(mode=mode)


class MinkowskiDirectMaxPoolingFunction:
    """``apply(in_map, out_map, in_feat, out_nrows, is_sorted=False)``: ``out[out_map[i]] = max of
    in_feat[in_map[i]]`` -> ``[out_nrows, C]`` (0 for rows nothing maps to)."""

    @staticmethod
    def apply(in_map, out_map, in_feat, out_nrows, is_sorted: bool = False):
        return scatter_max(in_feat[in_map.long()], out_map.long(), int(out_nrows))[0]
