"""``spconv.pytorch.pool``: spconv's pooling layers over sgn.sparse's pooling kernels.

Max pooling is the max over each window's active inputs (spconv's GPU semantics; its CPU path
starts from 0, and spconv 2.3.8's CPU build gives wrong values in several cases); average
pooling the mean over them; ``stride`` defaults to the kernel. The global pools return dense
``[B, C]`` (0 for a batch element without sites): spconv 2.3.8's ``SparseGlobalAvgPool`` returns
the mean of the first channel only, ``[B]``, which is a bug this one does not copy.
"""

from __future__ import annotations

from typing import Optional

import torch

from sgn.compat.spconv.core import ConvAlgo
from sgn.compat.spconv.errors import require, unsupported
from sgn.compat.spconv.pytorch import ops
from sgn.compat.spconv.pytorch.core import IndiceData, SparseConvTensor, assume_sites, expand_nd
from sgn.compat.spconv.pytorch.modules import SparseModule
from sgn.sparse.conv import eager_under_dynamo
from sgn.sparse.geometry import lift
from sgn.sparse.kernel_maps import strided_kernel_map, subm_kernel_map
from sgn.sparse.pool import global_avg_pool, global_max_pool, map_pool

_MAX_NUM_VOXELS_DURING_TRAINING = "max_num_voxels_during_training"


class _Pool(SparseModule):
    mode = "max"

    def __init__(self, ndim, kernel_size=3, stride=1, padding=0, dilation=1, indice_key: Optional[str] = None,
                 subm: bool = False, algo: Optional[ConvAlgo] = None, record_voxel_count: bool = False, name=None):
        super().__init__(name=name)
        if ndim > 3:
            raise unsupported(f"{ndim}D pooling")
        self.ndim = ndim
        self.kernel_size = expand_nd(ndim, kernel_size)
        self.stride = list(self.kernel_size) if stride is None else expand_nd(ndim, stride)
        self.padding = expand_nd(ndim, padding)
        self.dilation = expand_nd(ndim, dilation)
        self.subm = subm
        self.indice_key = indice_key
        self.algo = ConvAlgo.Native if algo is None else algo
        self.record_voxel_count = record_voxel_count
        if record_voxel_count and not subm:
            self.register_buffer(_MAX_NUM_VOXELS_DURING_TRAINING, torch.zeros(1, dtype=torch.int32))

    def extra_repr(self) -> str:
        return (f"kernel_size={self.kernel_size}, stride={self.stride}, padding={self.padding}, "
                f"dilation={self.dilation}, algo={self.algo}")

    def get_max_num_voxels(self) -> Optional[torch.Tensor]:
        return getattr(self, _MAX_NUM_VOXELS_DURING_TRAINING, None)

    @eager_under_dynamo  # torch.compile steps over the map cache; torch.export traces it
    def forward(self, input: SparseConvTensor) -> SparseConvTensor:
        require(isinstance(input, SparseConvTensor), f"expected a SparseConvTensor, got {type(input).__name__}")
        require(len(input.spatial_shape) == self.ndim,
                f"{type(self).__name__} expects a {self.ndim}D tensor, got spatial_shape {input.spatial_shape}")
        x = input.as_sparse_tensor()
        k, s, p, d = (lift(v, f) for v, f in ((self.kernel_size, 1), (self.stride, 1), (self.padding, 0),
                                              (self.dilation, 1)))
        indice_dict = input.indice_dict.copy()
        if self.subm:
            kmap = subm_kernel_map(x, k, d)
            y, data = x.derive(map_pool(x.features, kmap, self.mode)), dict(kmap=kmap)
            out_shape = list(input.spatial_shape)
        else:
            out_shape = ops.get_conv_output_size(input.spatial_shape, self.kernel_size, self.stride, self.padding,
                                                 self.dilation)
            rec = assume_sites(strided_kernel_map(x, k, s, p, d, out_shape=out_shape))
            y = x.derive(map_pool(x.features, rec.kmap, self.mode), rec.out_coords, rec.out_shape, rec.out_token)
            data = dict(record=rec)
            if self.record_voxel_count:
                buf = getattr(self, _MAX_NUM_VOXELS_DURING_TRAINING)
                buf.fill_(max(int(buf.item()), y.num_sites))
        if self.indice_key is not None:
            require(self.indice_key not in indice_dict, f"indice key {self.indice_key} exists")
            indice_dict[self.indice_key] = IndiceData(y.coords.contiguous(), input.indices, input.spatial_shape,
                                                      out_shape, self.subm, self.algo, self.kernel_size,
                                                      self.stride, self.dilation, self.padding, **data)
        return input._from_sparse(y, indice_dict)


class SparseMaxPool(_Pool):
    mode = "max"


class SparseAvgPool(_Pool):
    mode = "avg"


def _pool(base, ndim: int, name: str):
    def __init__(self, kernel_size, stride=None, padding=0, dilation=1, indice_key=None,
                 algo: Optional[ConvAlgo] = None, record_voxel_count: bool = False, name=None):
        base.__init__(self, ndim, kernel_size, stride, padding, dilation, indice_key=indice_key, algo=algo,
                      record_voxel_count=record_voxel_count, name=name)

    return type(name, (base,), {"__init__": __init__, "__module__": __name__})


SparseMaxPool1d = _pool(SparseMaxPool, 1, "SparseMaxPool1d")
SparseMaxPool2d = _pool(SparseMaxPool, 2, "SparseMaxPool2d")
SparseMaxPool3d = _pool(SparseMaxPool, 3, "SparseMaxPool3d")
SparseMaxPool4d = _pool(SparseMaxPool, 4, "SparseMaxPool4d")
SparseAvgPool1d = _pool(SparseAvgPool, 1, "SparseAvgPool1d")
SparseAvgPool2d = _pool(SparseAvgPool, 2, "SparseAvgPool2d")
SparseAvgPool3d = _pool(SparseAvgPool, 3, "SparseAvgPool3d")


class SparseGlobalMaxOrAvgPool(SparseModule):
    def __init__(self, is_mean: bool, name=None):
        super().__init__(name=name)
        self.is_mean = is_mean

    def forward(self, input: SparseConvTensor) -> torch.Tensor:
        require(isinstance(input, SparseConvTensor), f"expected a SparseConvTensor, got {type(input).__name__}")
        x = input.as_sparse_tensor()
        return global_avg_pool(x) if self.is_mean else global_max_pool(x)


class SparseGlobalAvgPool(SparseGlobalMaxOrAvgPool):
    def __init__(self, name=None):
        super().__init__(is_mean=True, name=name)


class SparseGlobalMaxPool(SparseGlobalMaxOrAvgPool):
    def __init__(self, name=None):
        super().__init__(is_mean=False, name=name)
