"""``SparseTensor``: features at active sites of a batched 3D grid, plus a kernel-map cache."""

from __future__ import annotations

import itertools
from typing import Sequence

import torch

from sgn.sparse.cache import KernelMapCache
from sgn.sparse.geometry import check_key_range

_tokens = itertools.count()


def new_coord_token() -> int:
    """A fresh identity for a coordinate set (kernel maps are cached per coordinate set)."""
    return next(_tokens)


class SparseTensor:
    """Sparse features on a ``batch_size x X x Y x Z`` grid.

    Args:
        features: ``[N, C]`` floating tensor, one row per active site.
        coords: ``[N, 4]`` int32 ``(b, x, y, z)``; unique rows (checked when a kernel map is built).
        spatial_shape: ``(X, Y, Z)``.
        batch_size: ``B``; every ``b`` must be in ``[0, B)``.
        check: validate dtypes, shapes, devices and coordinate ranges (costs one sync on GPU).

    Convolutions return a ``SparseTensor`` that shares this tensor's kernel-map cache
    (:attr:`kernel_maps`), so later layers with the same kernel (or ``indice_key``) reuse the maps.
    """

    def __init__(self, features: torch.Tensor, coords: torch.Tensor, spatial_shape: Sequence[int],
                 batch_size: int, *, check: bool = True):
        self.features = features
        self.coords = coords
        self.spatial_shape = tuple(int(s) for s in spatial_shape)
        self.batch_size = int(batch_size)
        if check:
            self._validate()
        self._maps = KernelMapCache()
        self._token = new_coord_token()

    @property
    def kernel_maps(self) -> KernelMapCache:
        """The kernel-map cache this tensor shares with the tensors derived from it."""
        return self._maps

    @property
    def coord_token(self) -> int:
        """The identity of this tensor's coordinate set (the same for tensors on the same sites)."""
        return self._token

    def derive(self, features: torch.Tensor, coords: torch.Tensor | None = None,
               spatial_shape: Sequence[int] | None = None, coord_token: int | None = None) -> "SparseTensor":
        """A tensor of this family (sharing the kernel-map cache): on the same sites when
        ``coords`` is None, else on ``coords`` / ``spatial_shape``, the coordinate set
        ``coord_token`` names (a new one when None). Not validated: for ops that made the sites."""
        out = SparseTensor(features, self.coords if coords is None else coords,
                           self.spatial_shape if spatial_shape is None else spatial_shape, self.batch_size,
                           check=False)
        out._maps = self._maps
        if coords is None:
            out._token = self._token
        elif coord_token is not None:
            out._token = coord_token
        return out

    def _validate(self) -> None:
        f, c = self.features, self.coords
        if not isinstance(f, torch.Tensor) or f.dim() != 2 or not f.is_floating_point():
            raise ValueError(f"features must be a floating [N, C] tensor, got "
                             f"{getattr(f, 'dtype', type(f))} of shape {tuple(getattr(f, 'shape', ()))}")
        if not isinstance(c, torch.Tensor) or c.dtype != torch.int32 or c.dim() != 2 or c.shape[1] != 4:
            raise ValueError(f"coords must be an int32 [N, 4] tensor (b, x, y, z), got "
                             f"{getattr(c, 'dtype', type(c))} of shape {tuple(getattr(c, 'shape', ()))}")
        if f.shape[0] != c.shape[0]:
            raise ValueError(f"features has {f.shape[0]} rows but coords has {c.shape[0]}")
        if f.device != c.device:
            raise ValueError(f"features are on {f.device} but coords on {c.device}")
        if len(self.spatial_shape) != 3 or min(self.spatial_shape) <= 0:
            raise ValueError(f"spatial_shape must be 3 positive ints, got {self.spatial_shape}")
        if self.batch_size <= 0:
            raise ValueError(f"batch_size must be positive, got {self.batch_size}")
        check_key_range(self.spatial_shape, self.batch_size)
        if c.shape[0] == 0:
            return
        lo = c.min(0).values.tolist()
        hi = c.max(0).values.tolist()
        names = ("b", "x", "y", "z")
        limits = (self.batch_size,) + self.spatial_shape
        for i in range(4):
            if lo[i] < 0:
                raise ValueError(f"coords column {names[i]} has negative value {lo[i]}")
            if hi[i] >= limits[i]:
                what = "batch_size" if i == 0 else f"spatial_shape[{i - 1}]"
                raise ValueError(f"coords column {names[i]} has value {hi[i]} >= {what} = {limits[i]}")

    # ------------------------------------------------------------------ views
    @property
    def num_sites(self) -> int:
        return self.coords.shape[0]

    def replace_features(self, features: torch.Tensor) -> "SparseTensor":
        """Same sites and kernel maps, new ``[N, C']`` features."""
        if features.shape[0] != self.coords.shape[0]:
            raise ValueError(f"replace_features: got {features.shape[0]} rows for {self.coords.shape[0]} sites")
        return self.derive(features)

    def dense(self) -> torch.Tensor:
        """``[B, C, X, Y, Z]`` with zeros at inactive sites (differentiable)."""
        c = self.coords.long()
        out = self.features.new_zeros((self.batch_size,) + self.spatial_shape + (self.features.shape[1],))
        out = out.index_put((c[:, 0], c[:, 1], c[:, 2], c[:, 3]), self.features)
        return out.permute(0, 4, 1, 2, 3).contiguous()

    @classmethod
    def from_dense(cls, x: torch.Tensor, mask: torch.Tensor | None = None) -> "SparseTensor":
        """From ``[B, C, X, Y, Z]``; ``mask [B, X, Y, Z]`` bool (default: any channel non-zero).
        Sites come out sorted by (b, x, y, z)."""
        if x.dim() != 5:
            raise ValueError(f"from_dense expects [B, C, X, Y, Z], got shape {tuple(x.shape)}")
        if mask is None:
            mask = (x != 0).any(1)
        elif mask.shape != (x.shape[0],) + x.shape[2:] or mask.dtype != torch.bool:
            raise ValueError(f"mask must be bool of shape {(x.shape[0],) + tuple(x.shape[2:])}, "
                             f"got {mask.dtype} {tuple(mask.shape)}")
        coords = mask.nonzero().int().contiguous()
        feats = x.permute(0, 2, 3, 4, 1)[mask]
        return cls(feats, coords, x.shape[2:], x.shape[0], check=False)

    def __repr__(self) -> str:
        return (f"SparseTensor(N={self.num_sites}, C={self.features.shape[1]}, spatial_shape={self.spatial_shape}, "
                f"batch_size={self.batch_size}, dtype={self.features.dtype}, device={self.features.device})")
