"""``spconv.pytorch.core``: ``SparseConvTensor`` with spconv 2.x's fields and semantics, over
``sgn.sparse``.

A ``SparseConvTensor`` holds what spconv's holds (``features``, ``indices [N, 1 + ndim]`` int32
``(b, *spatial)``, ``spatial_shape``, ``batch_size``, ``indice_dict``); the kernel maps its layers
build are sgn.sparse's, cached in a map cache that the tensors of one network share, so a layer
without an ``indice_key`` reuses a map an earlier layer of the same geometry built on the same
sites. ``indice_dict`` follows spconv: a layer's output gets a copy of its input's dict with the
layer's own entry added, so keys flow downstream only.
"""

from __future__ import annotations

from typing import Any, List, Optional, Sequence, Union

import torch
import torch.utils._pytree as pytree

from sgn.compat.spconv.core import ConvAlgo
from sgn.compat.spconv.errors import require, unsupported
from sgn.sparse.cache import KernelMapCache
from sgn.sparse.kernel_maps import ConvRecord, KernelMap
from sgn.sparse.tensor import CoordToken, SparseTensor, new_coord_token


class IndiceData:
    """What a conv or pool with an ``indice_key`` leaves for the layers after it (spconv's names):
    ``indices`` / ``spatial_shape`` are its input's, ``out_indices`` / ``out_spatial_shape`` its
    output's; ``kmap`` / ``record`` are sgn.sparse's map (a submanifold map, or the record of a
    strided / transposed conv or pool)."""

    def __init__(self, out_indices, indices, spatial_shape, out_spatial_shape, is_subm: bool, algo,
                 ksize: List[int], stride: List[int], dilation: List[int], padding: List[int],
                 kmap: Optional[KernelMap] = None, record: Optional[ConvRecord] = None, voxel_num=None):
        self.out_indices = out_indices
        self.indices = indices
        self.spatial_shape = spatial_shape
        self.out_spatial_shape = out_spatial_shape
        self.is_subm = is_subm
        self.algo = algo
        self.ksize = ksize
        self.stride = stride
        self.dilation = dilation
        self.padding = padding
        self.kmap = kmap
        self.record = record
        self.voxel_num = voxel_num

    @property
    def indice_pairs(self):
        raise unsupported("spconv's indice_pairs tensors (the kernel map here is IndiceData.kmap.nbr, "
                          "[N_out, K] int32 input rows)")

    @property
    def indice_pair_num(self):
        raise unsupported("spconv's indice_pair_num tensors (IndiceData.kmap.num_pairs counts the pairs)")


ImplicitGemmIndiceData = IndiceData  # one kind of data here, whatever the algo


def assume_sites(rec: ConvRecord) -> ConvRecord:
    """Under torch.export / torch.compile, a strided layer's output site count (data-dependent) is
    taken as >= 1, asserted when the graph runs, as is the site count of a SparseConvTensor made
    in the traced code (from a voxeliser's output, say): the BatchNorm1d that spconv networks put
    after a layer tests its input for emptiness, which a traced graph cannot do on an unknown
    count. (An exported network therefore refuses a frame with no site, or whose strided layer
    keeps none; eager runs take any frame.)"""
    if torch.compiler.is_compiling():
        torch._check(rec.out_coords.shape[0] >= 1)
    return rec


def expand_nd(ndim: int, val) -> List[int]:
    """An int or an ``ndim``-sequence as a list of ``ndim`` ints."""
    res = [val] * ndim if isinstance(val, int) else list(val)
    require(len(res) == ndim, f"expected an int or {ndim} values, got {val!r}")
    return [int(v) for v in res]


def _grid(indices: torch.Tensor) -> torch.Tensor:
    """``[N, 1 + ndim]`` int32 indices as sgn's 3D grid coords ``[N, 4]``."""
    if indices.shape[1] == 4:
        return indices.contiguous()
    pad = indices.new_zeros(indices.shape[0], 4 - indices.shape[1])
    return torch.cat([indices, pad], 1).contiguous()


class SparseConvTensor:
    """Sparse features on a ``batch_size x *spatial_shape`` grid, as spconv's.

    Args:
        features: ``[N, C]``.
        indices: ``[N, 1 + ndim]`` int32, ``(b, *spatial)`` in ``spatial_shape``'s axis order.
        spatial_shape: ``ndim`` sizes (1 to 3 dims; 4D raises ``NotImplementedError``).
        batch_size: ``B > 0``.
        grid, voxel_num, benchmark, permanent_thrust_allocator, enable_timer, force_algo:
            accepted and kept (spconv's buffers and profiling switches; sgn needs none of them).
    """

    def __init__(self, features: torch.Tensor, indices: torch.Tensor, spatial_shape: Union[Sequence[int], Any],
                 batch_size: int, grid: Optional[torch.Tensor] = None, voxel_num: Optional[torch.Tensor] = None,
                 indice_dict: Optional[dict] = None, benchmark: bool = False,
                 permanent_thrust_allocator: bool = False, enable_timer: bool = False,
                 force_algo: Optional[ConvAlgo] = None):
        require(isinstance(features, torch.Tensor) and features.dim() == 2,
                f"features must be a [N, C] tensor, got {getattr(features, 'shape', type(features))}")
        require(isinstance(indices, torch.Tensor) and indices.dim() == 2,
                f"indices must be a [N, 1 + ndim] tensor, got {getattr(indices, 'shape', type(indices))}")
        ndim = indices.shape[1] - 1
        require(len(spatial_shape) == ndim, f"spatial shape must equal to ndim: spatial_shape {list(spatial_shape)} "
                                            f"for indices [N, {indices.shape[1]}]")
        require(indices.dtype == torch.int32, f"only support int32 indices, got {indices.dtype}")
        require(batch_size > 0, f"batch_size must be positive, got {batch_size}")
        if features.dtype in (torch.qint8, torch.int8, torch.quint8):
            raise unsupported("int8 / quantized sparse tensors")
        if ndim > 3:
            raise unsupported(f"{ndim}D sparse tensors (1D, 2D and 3D are supported)")
        if torch.compiler.is_compiling():  # traced with a data-dependent count: see assume_sites
            torch._check(features.shape[0] >= 1)
        self._features = features
        self._indices = indices
        self.spatial_shape = [int(v) for v in spatial_shape]
        self.batch_size = int(batch_size)
        self.indice_dict = {} if indice_dict is None else indice_dict
        self.grid = torch.Tensor() if grid is None else grid
        self.voxel_num = voxel_num
        self.benchmark = benchmark
        self.benchmark_record: dict = {}
        self.thrust_allocator = None
        self._timer = None
        self.force_algo = force_algo
        self.int8_scale = None
        self._maps = KernelMapCache()  # shared by the tensors one network derives from this one
        self._token: Optional[CoordToken] = None  # the coordinate set of ``indices`` (sgn's map cache key)
        self._grid_coords: Optional[torch.Tensor] = None

    # ------------------------------------------------------------------ spconv's fields
    @property
    def features(self) -> torch.Tensor:
        return self._features

    @features.setter
    def features(self, val):
        raise ValueError("you can't set feature directly, use 'x = x.replace_feature(your_new_feature)'"
                         " to generate new SparseConvTensor instead.")

    @property
    def indices(self) -> torch.Tensor:
        return self._indices

    @indices.setter
    def indices(self, val: torch.Tensor) -> None:
        self._indices = val
        self._token, self._grid_coords = None, None  # other sites: other maps

    @property
    def is_quantized(self) -> bool:
        return False

    @property
    def spatial_size(self) -> int:
        n = 1
        for s in self.spatial_shape:
            n *= s
        return n

    def __repr__(self) -> str:
        return f"SparseConvTensor[shape={self._features.shape}]"

    def q_scale(self):
        raise ValueError("sparse tensor must be quantized")

    def dequantize(self):
        raise unsupported("int8 / quantized sparse tensors")

    # ------------------------------------------------------------------ copies
    def shadow_copy(self) -> "SparseConvTensor":
        """A new tensor with every member the same (the same indice_dict object)."""
        out = SparseConvTensor.__new__(SparseConvTensor)
        out.__dict__.update(self.__dict__)
        return out

    def replace_feature(self, feature: torch.Tensor) -> "SparseConvTensor":
        out = self.shadow_copy()
        out._features = feature
        return out

    def select_by_index(self, valid_indices: torch.Tensor) -> "SparseConvTensor":
        out = self.shadow_copy()
        out.indices = self._indices[valid_indices]
        out._features = self._features[valid_indices]
        out.indice_dict = {}  # spconv clears it: the maps no longer fit the sites
        out._maps = KernelMapCache()
        return out

    def minus(self) -> "SparseConvTensor":
        return self.replace_feature(-self._features)

    def sparse_rows(self):
        """The tensors with a row per site (features, indices): what torch.compile marks dynamic
        around a sparse layer (sgn.sparse.conv.eager_under_dynamo)."""
        return self._features, self._indices

    def find_indice_pair(self, key) -> Optional[IndiceData]:
        if key is None:
            return None
        return self.indice_dict.get(key)

    # ------------------------------------------------------------------ dense
    @classmethod
    def from_dense(cls, x: torch.Tensor) -> "SparseConvTensor":
        """From a channels-last ``[B, *spatial, C]`` tensor: the sites where any channel is non-zero,
        in (b, *spatial) order."""
        mask = (x != 0).any(-1)
        indices = mask.nonzero().int().contiguous()
        return cls(x[mask], indices, list(x.shape[1:-1]), x.shape[0])

    def dense(self, channels_first: bool = True) -> torch.Tensor:
        """``[B, C, *spatial_shape]`` (``[B, *spatial_shape, C]`` with ``channels_first=False``)."""
        return self.as_sparse_tensor().dense(channels_first)

    def __add__(self, other):
        require(isinstance(other, (SparseConvTensor, torch.Tensor)), f"can't add {type(other).__name__}")
        other_features = other if isinstance(other, torch.Tensor) else other.features
        return self.replace_feature(self._features + other_features)

    __radd__ = __add__

    def __iadd__(self, other):
        require(isinstance(other, (SparseConvTensor, torch.Tensor)), f"can't add {type(other).__name__}")
        self._features = self._features + (other if isinstance(other, torch.Tensor) else other.features)
        return self

    # ------------------------------------------------------------------ sgn.sparse underneath
    def as_sparse_tensor(self) -> SparseTensor:
        """This tensor as an ``sgn.sparse.SparseTensor`` (the same features and sites; its layers'
        kernel-map cache)."""
        if self._token is None:
            self._token = new_coord_token()
        if self._grid_coords is None:
            self._grid_coords = _grid(self._indices)
        return SparseTensor.on_grid(self._features, self._grid_coords, self.spatial_shape, self.batch_size,
                                    maps=self._maps, token=self._token)

    def _from_sparse(self, y: SparseTensor, indice_dict: dict) -> "SparseConvTensor":
        """The output of a layer: this tensor's members, ``y``'s features and sites."""
        out = self.shadow_copy()
        out._features = y.features
        out._indices = y.coords.contiguous()
        out.spatial_shape = list(y.spatial_shape)
        out.indice_dict = indice_dict
        out._maps, out._token, out._grid_coords = y.kernel_maps, y.coord_token, y.grid_coords
        return out


def _flatten(t: SparseConvTensor):
    return [t.features, t.indices], (tuple(t.spatial_shape), t.batch_size)


def _flatten_with_keys(t: SparseConvTensor):
    return [(pytree.GetAttrKey("features"), t.features), (pytree.GetAttrKey("indices"), t.indices)], \
        (tuple(t.spatial_shape), t.batch_size)


def _unflatten(children, context) -> SparseConvTensor:
    return SparseConvTensor(children[0], children[1], list(context[0]), context[1])


# A SparseConvTensor can be an input or output of torch.export / AOTInductor / torch.compile: it
# flattens to (features, indices) with (spatial_shape, batch_size) as static context. (The kernel
# maps and indice_dict stay with the Python object: a rebuilt tensor starts with none.)
pytree.register_pytree_node(SparseConvTensor, _flatten, _unflatten,
                            serialized_type_name="sgn.compat.spconv.SparseConvTensor",
                            flatten_with_keys_fn=_flatten_with_keys)


def scatter_nd(indices: torch.Tensor, updates: torch.Tensor, shape: List[int]) -> torch.Tensor:
    """spconv's scatter_nd: ``updates`` written at ``indices`` into zeros of ``shape`` (repeated
    indices: one of them wins, as in spconv)."""
    ret = torch.zeros(*shape, dtype=updates.dtype, device=updates.device)
    ndim = indices.shape[-1]
    flat = indices.view(-1, ndim).long()
    ret[tuple(flat[:, i] for i in range(ndim))] = updates.view(*(list(indices.shape[:-1]) + shape[ndim:]))
    return ret
