"""``MinkowskiPruning``: keep the rows where a mask is True, on a new map ``(ts, "pruned")`` (rows
in the input's order)."""

from __future__ import annotations

import torch

from sgn.compat.MinkowskiEngine.common import MinkowskiModuleBase
from sgn.compat.MinkowskiEngine.coordinate_map_key import CoordinateMapKey
from sgn.compat.MinkowskiEngine.errors import require
from sgn.compat.MinkowskiEngine.sparse_tensor import SparseTensor


def prune(in_feat: torch.Tensor, mask: torch.Tensor, in_key: CoordinateMapKey, out_key: CoordinateMapKey | None,
          manager) -> tuple[torch.Tensor, CoordinateMapKey]:
    require(isinstance(mask, torch.Tensor), f"mask must be a torch.Tensor, got {type(mask).__name__}")
    mask = mask.reshape(-1)
    require(mask.numel() == in_feat.shape[0],
            f"mask has {mask.numel()} entries for a tensor of {in_feat.shape[0]} rows")
    keep = mask.to(in_feat.device).bool()
    key = manager.prune(in_key, keep)
    if out_key is not None and not out_key.is_key_set():
        out_key.set_key(key.value)
    return in_feat[keep], key


class MinkowskiPruningFunction:
    """``apply(in_feat, mask, in_coords_key, out_coords_key=None, coords_manager=None)``."""

    @staticmethod
    def apply(in_feat, mask, in_coords_key, out_coords_key=None, coords_manager=None):
        return prune(in_feat, mask, in_coords_key, out_coords_key, coords_manager)[0]


class MinkowskiPruning(MinkowskiModuleBase):
    """``MinkowskiPruning()(input, mask)``: ``mask [N]`` bool; the rows where it is True."""

    def forward(self, input: SparseTensor, mask: torch.Tensor) -> SparseTensor:
        """input ``[N, C]``, mask ``[N]`` -> ``[mask.sum(), C]``."""
        require(isinstance(input, SparseTensor), f"{type(self).__name__} expects a SparseTensor")
        feats, key = prune(input.F, mask, input.coordinate_map_key, None, input.coordinate_manager)
        return SparseTensor._on_map(feats, key, input.coordinate_manager)

    def __repr__(self) -> str:
        return type(self).__name__ + "()"
