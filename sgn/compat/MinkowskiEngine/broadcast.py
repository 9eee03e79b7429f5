"""ME's broadcast layers (``MinkowskiBroadcast``): a global (origin-map) tensor ``[B, C]`` applied to
every row of a sparse tensor by its batch index."""

from __future__ import annotations

import torch
from torch.nn import Module

from sgn.compat.MinkowskiEngine.common import MinkowskiModuleBase
from sgn.compat.MinkowskiEngine.constants import BroadcastMode
from sgn.compat.MinkowskiEngine.errors import require
from sgn.compat.MinkowskiEngine.sparse_tensor import SparseTensor


def broadcast_rows(input: SparseTensor, glob: torch.Tensor) -> torch.Tensor:
    """``glob [B, C']`` (one row per origin row) gathered to ``input``'s rows: ``[N, C']``."""
    manager = input.coordinate_manager
    b = manager.size(manager.origin())
    require(glob.shape[0] == b, f"Invalid in_feat_glob size {glob.shape[0]} != {b} (the batch items of the "
                                f"coordinate manager)")
    return glob[manager.origin_rows(input.coordinate_map_key)]


def broadcast(features: torch.Tensor, glob: torch.Tensor, mode: BroadcastMode, input: SparseTensor) -> torch.Tensor:
    require(features.shape[1] == glob.shape[1], f"Invalid feature sizes {features.shape[1]} != {glob.shape[1]}")
    rows = broadcast_rows(input, glob)
    if mode == BroadcastMode.ELEMENTWISE_ADDITON:
        return features + rows
    if mode == BroadcastMode.ELEMENTWISE_MULTIPLICATION:
        return features * rows
    raise ValueError(f"invalid broadcast mode {mode!r}")


class MinkowskiBroadcastFunction:
    """``apply(input_features, input_features_global, operation_type, in_coords_key, glob_coords_key,
    coords_manager)``."""

    @staticmethod
    def apply(input_features, input_features_global, operation_type, in_coords_key, glob_coords_key,
              coords_manager):
        x = SparseTensor._on_map(input_features, in_coords_key, coords_manager)
        return broadcast(input_features, input_features_global, operation_type, x)


class MinkowskiBroadcastBase(MinkowskiModuleBase):
    def __init__(self, operation_type: BroadcastMode):
        super().__init__()
        require(isinstance(operation_type, BroadcastMode), f"operation_type must be a BroadcastMode, got "
                                                           f"{operation_type!r}")
        self.operation_type = operation_type

    def forward(self, input: SparseTensor, input_glob: SparseTensor) -> SparseTensor:
        """input ``[N, C]``, input_glob ``[B, C]`` (a global pooling's) -> ``[N, C]``."""
        require(isinstance(input, SparseTensor), f"{type(self).__name__} expects a SparseTensor")
        return input._with_features(broadcast(input.F, input_glob.F, self.operation_type, input))

    def __repr__(self) -> str:
        return type(self).__name__


class MinkowskiBroadcastAddition(MinkowskiBroadcastBase):
    """``y_u = x_u + g_b`` (``b`` the batch index of ``u``)."""

    def __init__(self):
        super().__init__(BroadcastMode.ELEMENTWISE_ADDITON)


class MinkowskiBroadcastMultiplication(MinkowskiBroadcastBase):
    """``y_u = x_u * g_b``."""

    def __init__(self):
        super().__init__(BroadcastMode.ELEMENTWISE_MULTIPLICATION)


class MinkowskiBroadcast(Module):
    """``y_u = g_b``: the global features copied to every row (``input`` gives the coordinates)."""

    def forward(self, input: SparseTensor, input_glob: SparseTensor) -> SparseTensor:
        require(isinstance(input, SparseTensor) and isinstance(input_glob, SparseTensor),
                f"{type(self).__name__} expects two SparseTensors")
        return input._with_features(broadcast_rows(input, input_glob.F))

    def __repr__(self) -> str:
        return type(self).__name__


class MinkowskiBroadcastConcatenation(MinkowskiBroadcast):
    """``y_u = [x_u, g_b]``."""

    def forward(self, input: SparseTensor, input_glob: SparseTensor) -> SparseTensor:
        require(isinstance(input, SparseTensor) and isinstance(input_glob, SparseTensor),
                f"{type(self).__name__} expects two SparseTensors")
        return input._with_features(torch.cat((input.F, broadcast_rows(input, input_glob.F)), dim=1))
