"""``SparseTensor``: features at active sites of a batched 3D grid, plus a kernel-map cache."""

from __future__ import annotations

import copy
import math
from typing import Sequence

import torch

from sgn.sparse.cache import KernelMapCache
from sgn.sparse.geometry import check_key_range, lift

class CoordToken:
    """The identity of a coordinate set (kernel maps are cached per coordinate set): equal only
    to itself. (An object rather than a counter, so that code compiled by torch.compile makes
    new ones without a guard on global state.)"""

    __slots__ = ()

    def __repr__(self) -> str:
        return f"<coordinate set {id(self):#x}>"


def new_coord_token() -> CoordToken:
    """A fresh identity for a coordinate set."""
    return CoordToken()


def _to_grid(coords: torch.Tensor) -> torch.Tensor:
    """``[N, 1 + ndim]`` coords as the 3D grid's ``[N, 4]`` (trailing axes 0), contiguous."""
    pad = coords.new_zeros(coords.shape[0], 4 - coords.shape[1])
    return torch.cat([coords, pad], 1).contiguous()


class SparseTensor:
    """Sparse features on a ``batch_size x *spatial_shape`` grid of 1, 2 or 3 dimensions.

    Args:
        features: ``[N, C]`` floating tensor, one row per active site.
        coords: ``[N, 1 + ndim]`` int32 ``(b, x[, y[, z]])``; unique rows (checked when a kernel
            map is built).
        spatial_shape: ``ndim`` sizes, e.g. ``(X, Y, Z)`` or ``(H, W)``.
        batch_size: ``B``; every ``b`` must be in ``[0, B)``.
        check: validate dtypes, shapes, devices and coordinate ranges (costs one sync on GPU).

    Convolutions return a ``SparseTensor`` that shares this tensor's kernel-map cache
    (:attr:`kernel_maps`), so later layers with the same kernel (or ``indice_key``) reuse the maps.
    A 1D or 2D tensor is a 3D grid of depth 1 inside (:attr:`grid_coords`, :attr:`grid_shape`);
    its API (coords, spatial_shape, ``dense()``) is 1D / 2D.
    """

    def __init__(self, features: torch.Tensor, coords: torch.Tensor, spatial_shape: Sequence[int],
                 batch_size: int, *, check: bool = True):
        self.features = features
        self.spatial_shape = tuple(int(s) for s in spatial_shape)
        self.batch_size = int(batch_size)
        self._coords = coords
        if check:
            self._validate()
        self._grid = coords if self.ndim == 3 else _to_grid(coords)
        self._maps = KernelMapCache()
        self._token = new_coord_token()

    @classmethod
    def on_grid(cls, features: torch.Tensor, grid_coords: torch.Tensor, spatial_shape: Sequence[int],
                batch_size: int, *, maps: KernelMapCache | None = None, token: CoordToken | None = None) -> "SparseTensor":
        """A tensor of ``len(spatial_shape)`` dims from its 3D grid coords ``[N, 4]`` (not validated),
        in the kernel-map cache ``maps`` (a new one by default) as coordinate set ``token`` (a new
        one by default): for layers that keep their own tensors (sgn.compat.spconv)."""
        out = cls.__new__(cls)
        out.features = features
        out.spatial_shape = tuple(int(s) for s in spatial_shape)
        out.batch_size = int(batch_size)
        out._grid = grid_coords
        out._coords = grid_coords if out.ndim == 3 else grid_coords[:, : 1 + out.ndim]
        out._maps = KernelMapCache() if maps is None else maps
        out._token = new_coord_token() if token is None else token
        return out

    @property
    def ndim(self) -> int:
        """The number of spatial dimensions (1, 2 or 3)."""
        return len(self.spatial_shape)

    @property
    def coords(self) -> torch.Tensor:
        """``[N, 1 + ndim]`` int32 ``(b, x[, y[, z]])``."""
        return self._coords

    @property
    def grid_coords(self) -> torch.Tensor:
        """``[N, 4]`` int32: the sites on the 3D grid the kernels work on (trailing axes 0)."""
        return self._grid

    @property
    def grid_shape(self) -> tuple[int, int, int]:
        """The 3D grid's ``(X, Y, Z)``: ``spatial_shape`` with trailing 1s."""
        return lift(self.spatial_shape, 1)

    @property
    def kernel_maps(self) -> KernelMapCache:
        """The kernel-map cache this tensor shares with the tensors derived from it."""
        return self._maps

    @property
    def coord_token(self) -> CoordToken:
        """The identity of this tensor's coordinate set (the same for tensors on the same sites)."""
        return self._token

    def derive(self, features: torch.Tensor, grid_coords: torch.Tensor | None = None,
               spatial_shape: Sequence[int] | None = None, coord_token: CoordToken | None = None) -> "SparseTensor":
        """A tensor of this family (sharing the kernel-map cache) and of this tensor's type and
        ndim: on the same sites when ``grid_coords`` is None, else on ``grid_coords`` [N', 4] /
        ``spatial_shape`` (ndim entries), the coordinate set ``coord_token`` names (a new one when
        None). Not validated: for ops that made the sites."""
        if grid_coords is None:
            out = copy.copy(self)
            out.features = features
            return out
        out = copy.copy(self)
        out.features = features
        out.spatial_shape = tuple(int(s) for s in (self.spatial_shape if spatial_shape is None else spatial_shape))
        out._grid = grid_coords
        out._coords = grid_coords if out.ndim == 3 else grid_coords[:, : 1 + out.ndim]
        out._token = new_coord_token() if coord_token is None else coord_token
        return out

    def _validate(self) -> None:
        f, c, nd = self.features, self._coords, self.ndim
        if not isinstance(f, torch.Tensor) or f.dim() != 2 or not f.is_floating_point():
            raise ValueError(f"features must be a floating [N, C] tensor, got "
                             f"{getattr(f, 'dtype', type(f))} of shape {tuple(getattr(f, 'shape', ()))}")
        if nd not in (1, 2, 3) or min(self.spatial_shape) <= 0:
            raise ValueError(f"spatial_shape must be 1, 2 or 3 positive ints, got {self.spatial_shape}")
        names = ("b", "x", "y", "z")[: 1 + nd]
        if not isinstance(c, torch.Tensor) or c.dtype != torch.int32 or c.dim() != 2 or c.shape[1] != 1 + nd:
            raise ValueError(f"coords must be an int32 [N, {1 + nd}] tensor ({', '.join(names)}) for a "
                             f"{nd}D spatial_shape, got {getattr(c, 'dtype', type(c))} of shape "
                             f"{tuple(getattr(c, 'shape', ()))}")
        if f.shape[0] != c.shape[0]:
            raise ValueError(f"features has {f.shape[0]} rows but coords has {c.shape[0]}")
        if f.device != c.device:
            raise ValueError(f"features are on {f.device} but coords on {c.device}")
        if self.batch_size <= 0:
            raise ValueError(f"batch_size must be positive, got {self.batch_size}")
        check_key_range(self.spatial_shape, self.batch_size)
        if c.shape[0] == 0:
            return
        lo = c.min(0).values.tolist()
        hi = c.max(0).values.tolist()
        limits = (self.batch_size,) + self.spatial_shape
        for i in range(1 + nd):
            if lo[i] < 0:
                raise ValueError(f"coords column {names[i]} has negative value {lo[i]}")
            if hi[i] >= limits[i]:
                what = "batch_size" if i == 0 else f"spatial_shape[{i - 1}]"
                raise ValueError(f"coords column {names[i]} has value {hi[i]} >= {what} = {limits[i]}")

    # ------------------------------------------------------------------ views
    @property
    def num_sites(self) -> int:
        return self._coords.shape[0]

    def replace_features(self, features: torch.Tensor) -> "SparseTensor":
        """Same sites and kernel maps, new ``[N, C']`` features."""
        if features.shape[0] != self.num_sites:
            raise ValueError(f"replace_features: got {features.shape[0]} rows for {self.num_sites} sites")
        return self.derive(features)

    replace_feature = replace_features  # spconv's name

    def __add__(self, other: "SparseTensor") -> "SparseTensor":
        """Feature sum of two tensors on the same sites (the same coordinate set, or equal coords)."""
        if not isinstance(other, SparseTensor):
            return NotImplemented
        if other.coord_token != self.coord_token:
            if (other.spatial_shape != self.spatial_shape or other.batch_size != self.batch_size
                    or not torch.equal(other.coords, self.coords)):
                raise ValueError(f"+ of sparse tensors on different sites: {self!r} and {other!r}")
        if other.features.shape != self.features.shape:
            raise ValueError(f"+ of sparse tensors with features {tuple(self.features.shape)} and "
                             f"{tuple(other.features.shape)}")
        return self.derive(self.features + other.features)

    def to(self, *args, **kwargs) -> "SparseTensor":
        """Features (and, for a device, coords) moved or cast as ``torch.Tensor.to``; a change of
        device starts a new kernel-map cache (maps live on a device)."""
        features = self.features.to(*args, **kwargs)
        if features.device == self.features.device:
            return self.derive(features)
        out = type(self).on_grid(features, self._grid.to(features.device), self.spatial_shape, self.batch_size)
        return out

    def cuda(self, device: int | str | torch.device | None = None) -> "SparseTensor":
        if device is None:
            return self.to("cuda")
        return self.to(f"cuda:{device}" if isinstance(device, int) else device)

    def cpu(self) -> "SparseTensor":
        return self.to("cpu")

    def dense(self, channels_first: bool = True) -> torch.Tensor:
        """``[B, C, *spatial_shape]`` with zeros at inactive sites (differentiable); channels last
        ``[B, *spatial_shape, C]`` with ``channels_first=False``."""
        c = self._coords.long()
        C = self.features.shape[1]
        if not channels_first:
            out = self.features.new_zeros((self.batch_size,) + self.spatial_shape + (C,))
            return out.index_put(tuple(c[:, i] for i in range(c.shape[1])), self.features)
        # each site's C values written straight into the channels-first layout (out[b, :, s]):
        # 5x faster than channels last and a permuting copy (and so is its backward, a gather)
        site = c[:, 1]
        for i in range(1, self.ndim):
            site = site * self.spatial_shape[i] + c[:, 1 + i]
        out = self.features.new_zeros((self.batch_size, C, math.prod(self.spatial_shape)))
        out = torch.ops.aten.index_put_(out, [c[:, 0], None, site], self.features)  # (a fresh tensor)
        return out.view((self.batch_size, C) + self.spatial_shape)

    @classmethod
    def from_dense(cls, x: torch.Tensor, mask: torch.Tensor | None = None) -> "SparseTensor":
        """From channels-first ``[B, C, *spatial]`` (1 to 3 spatial dims); ``mask [B, *spatial]``
        bool (default: any channel non-zero). Sites come out sorted by (b, x, ...)."""
        if x.dim() not in (3, 4, 5):
            raise ValueError(f"from_dense expects [B, C, *spatial] with 1-3 spatial dims, got shape {tuple(x.shape)}")
        if mask is None:
            mask = (x != 0).any(1)
        elif mask.shape != (x.shape[0],) + x.shape[2:] or mask.dtype != torch.bool:
            raise ValueError(f"mask must be bool of shape {(x.shape[0],) + tuple(x.shape[2:])}, "
                             f"got {mask.dtype} {tuple(mask.shape)}")
        coords = mask.nonzero().int().contiguous()
        feats = x.movedim(1, -1)[mask]
        return cls(feats, coords, x.shape[2:], x.shape[0], check=False)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(N={self.num_sites}, C={self.features.shape[1]}, "
                f"spatial_shape={self.spatial_shape}, batch_size={self.batch_size}, dtype={self.features.dtype}, "
                f"device={self.features.device})")
