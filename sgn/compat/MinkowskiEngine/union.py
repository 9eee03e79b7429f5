"""``MinkowskiUnion``: the union of sparse tensors of one manager, features of shared coordinates
summed, on a merged map at the smallest tensor stride."""

from __future__ import annotations

import torch
from torch.nn import Module

from sgn.compat.MinkowskiEngine.coordinate_map_key import CoordinateMapKey
from sgn.compat.MinkowskiEngine.errors import require
from sgn.compat.MinkowskiEngine.sparse_tensor import SparseTensor


def union(in_keys: list, out_key: CoordinateMapKey, manager, feats: list) -> torch.Tensor:
    require(len(feats) > 1, "input must be a set with at least 2 Tensors")
    require(len(feats) == len(in_keys), "The input features and keys must have the same length")
    maps = manager.union_map(in_keys, out_key)
    out = feats[0].new_zeros((manager.size(out_key), feats[0].shape[1]))
    for f, m in zip(feats, maps):
        out = out.index_add(0, m[1], f[m[0]])
    return out


class MinkowskiUnionFunction:
    """``apply(in_coords_keys, out_coords_key, coordinate_manager, *in_feats)``."""

    @staticmethod
    def apply(in_coords_keys, out_coords_key, coordinate_manager, *in_feats):
        return union(list(in_coords_keys), out_coords_key, coordinate_manager, list(in_feats))


class MinkowskiUnion(Module):
    """``MinkowskiUnion()(*inputs)``: at least two SparseTensors of one coordinate manager."""

    def forward(self, *inputs: SparseTensor) -> SparseTensor:
        require(len(inputs) > 1, "input must be a set with at least 2 SparseTensors")
        for s in inputs:
            require(isinstance(s, SparseTensor), "Inputs must be sparse tensors.")
            require(s.coordinate_manager is inputs[0].coordinate_manager,
                    "Invalid coordinate manager. All inputs must have the same coordinate manager.")
        manager = inputs[0].coordinate_manager
        out_key = CoordinateMapKey(inputs[0].coordinate_map_key.get_coordinate_size())
        out = union([s.coordinate_map_key for s in inputs], out_key, manager, [s.F for s in inputs])
        return SparseTensor._on_map(out, out_key, manager)

    def __repr__(self) -> str:
        return type(self).__name__ + "()"
