"""Hash-based sparse convolution (1D / 2D / 3D: submanifold, strided, transposed, inverse), pooling
and scatter ops (C++ extension ``sgn._C``, torch fallback).

>>> x = SparseTensor(features, coords, spatial_shape=(128, 128, 16), batch_size=2)
>>> y = SubMConv3d(16, 32, kernel_size=3)(x)          # same sites, 32 channels
>>> z = SparseConv3d(32, 64, 3, stride=2, padding=1, indice_key="down1")(y)
>>> u = SparseInverseConv3d(64, 32, 3, indice_key="down1")(z)   # back at y's sites
"""

from sgn.sparse import functional
from sgn.sparse.cache import KernelMapCache, MapKey
from sgn.sparse.conv import conv_with_map
from sgn.sparse.kernel_maps import KernelMap
from sgn.sparse.scatter import scatter_max, scatter_mean, scatter_sum, unique_coords
from sgn.sparse.modules import (SparseAvgPool1d, SparseAvgPool2d, SparseAvgPool3d, SparseConv1d, SparseConv2d,
                                SparseConv3d, SparseConvTranspose1d, SparseConvTranspose2d, SparseConvTranspose3d,
                                SparseGlobalAvgPool, SparseGlobalMaxPool, SparseInverseConv1d, SparseInverseConv2d,
                                SparseInverseConv3d, SparseMaxPool1d, SparseMaxPool2d, SparseMaxPool3d,
                                SparseSequential, SubMConv1d, SubMConv2d, SubMConv3d, ToDense)
from sgn.sparse.ops import backend_info, get_backend, get_cuda_conv_algo, set_backend, set_cuda_conv_algo
from sgn.sparse.tensor import SparseTensor

__all__ = [
    "SparseTensor", "SubMConv1d", "SubMConv2d", "SubMConv3d", "SparseConv1d", "SparseConv2d", "SparseConv3d",
    "SparseConvTranspose1d", "SparseConvTranspose2d", "SparseConvTranspose3d", "SparseInverseConv1d",
    "SparseInverseConv2d", "SparseInverseConv3d", "SparseMaxPool1d", "SparseMaxPool2d", "SparseMaxPool3d",
    "SparseAvgPool1d", "SparseAvgPool2d", "SparseAvgPool3d", "SparseGlobalMaxPool", "SparseGlobalAvgPool",
    "SparseSequential", "ToDense", "KernelMap", "KernelMapCache", "MapKey",
    "conv_with_map", "functional",
    "scatter_sum", "scatter_mean", "scatter_max", "unique_coords", "set_backend", "get_backend", "backend_info",
    "set_cuda_conv_algo", "get_cuda_conv_algo",
]
