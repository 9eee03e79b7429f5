"""Linear interpolation of a sparse tensor at continuous points (``MinkowskiInterpolation``,
``SparseTensor.features_at_coordinates``): each point takes ``sum_corner w * F[corner]`` over the
``2^D`` corners of its cell that the tensor has, ``w = prod(1 - |x - corner| / tensor_stride)``
(not renormalised when corners are missing, as in ME)."""

from __future__ import annotations

import torch

from sgn.compat.MinkowskiEngine.common import MinkowskiModuleBase
from sgn.compat.MinkowskiEngine.errors import require
from sgn.compat.MinkowskiEngine.spmm import spmm


def interpolate_features(features: torch.Tensor, key, manager, tfield: torch.Tensor):
    """``(features [M, C], in_map, out_map, weights)``: the features ``[N, C]`` of ``key``'s map
    interpolated at ``tfield [M, 1 + D]``."""
    require(tfield.dim() == 2 and tfield.shape[1] == manager.D + 1,
            f"tfield must be [M, {manager.D + 1}] (batch index first), got {tuple(tfield.shape)}")
    in_map, out_map, weights = manager.interpolation_map_weight(key, tfield)
    feats = spmm(out_map, in_map, weights, torch.Size([tfield.shape[0], features.shape[0]]), features)
    return feats, in_map, out_map, weights


class MinkowskiInterpolationFunction:
    """``apply(input_features, tfield, in_coordinate_map_key, coordinate_manager)`` ->
    ``(out_feat, in_map, out_map, weights)``."""

    @staticmethod
    def apply(input_features, tfield, in_coordinate_map_key, coordinate_manager=None):
        return interpolate_features(input_features, in_coordinate_map_key, coordinate_manager, tfield)


class MinkowskiInterpolation(MinkowskiModuleBase):
    """``MinkowskiInterpolation(return_kernel_map=False, return_weights=False)(input, tfield)``:
    interpolated features ``[M, C]`` (and ``(in_map, out_map)`` / ``weights`` when asked)."""

    def __init__(self, return_kernel_map: bool = False, return_weights: bool = False):
        super().__init__()
        self.return_kernel_map = return_kernel_map
        self.return_weights = return_weights

    def forward(self, input, tfield: torch.Tensor):
        """input: SparseTensor ``[N, C]``; tfield ``[M, 1 + D]`` -> ``[M, C]``."""
        out_feat, in_map, out_map, weights = interpolate_features(input.F, input.coordinate_map_key,
                                                                  input.coordinate_manager, tfield)
        ret = [out_feat]
        if self.return_kernel_map:
            ret.append((in_map, out_map))
        if self.return_weights:
            ret.append(weights)
        return tuple(ret) if len(ret) > 1 else out_feat

    def __repr__(self) -> str:
        return type(self).__name__ + "()"
