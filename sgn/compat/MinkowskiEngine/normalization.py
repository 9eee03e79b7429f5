"""ME's normalization layers (``MinkowskiNormalization``): batch norm (``bn`` a
``torch.nn.BatchNorm1d`` over the features, so ME checkpoints load), sync batch norm, and instance
norm per batch item (``weight`` / ``bias`` ``[1, C]``)."""

from __future__ import annotations

import torch
import torch.nn as nn
from torch.nn import Module

from sgn.compat.MinkowskiEngine.common import MinkowskiModuleBase
from sgn.compat.MinkowskiEngine.errors import require
from sgn.compat.MinkowskiEngine.sparse_tensor import SparseTensor
from sgn.sparse.scatter import scatter_mean


def _wrap(input, features: torch.Tensor):
    """``features`` on ``input``'s coordinates (a SparseTensor or a TensorField, as ``input``)."""
    return input._with_features(features)


class MinkowskiBatchNorm(Module):
    """``MinkowskiBatchNorm(num_features, eps=1e-5, momentum=0.1, affine=True,
    track_running_stats=True)``: ``torch.nn.BatchNorm1d`` over ``F [N, C]``."""

    def __init__(self, num_features, eps=1e-5, momentum=0.1, affine=True, track_running_stats=True):
        super().__init__()
        self.bn = nn.BatchNorm1d(num_features, eps=eps, momentum=momentum, affine=affine,
                                 track_running_stats=track_running_stats)

    def forward(self, input):
        """input ``[N, C]`` -> ``[N, C]``, same coordinates."""
        return _wrap(input, self.bn(input.F))

    def __repr__(self) -> str:
        bn = self.bn
        return (type(self).__name__ + f"({bn.num_features}, eps={bn.eps}, momentum={bn.momentum}, affine={bn.affine}"
                                      f", track_running_stats={bn.track_running_stats})")


class MinkowskiSyncBatchNorm(MinkowskiBatchNorm):
    """``torch.nn.SyncBatchNorm`` over the features (``process_group``: torch's)."""

    def __init__(self, num_features, eps=1e-5, momentum=0.1, affine=True, track_running_stats=True,
                 process_group=None):
        Module.__init__(self)
        self.bn = nn.SyncBatchNorm(num_features, eps=eps, momentum=momentum, affine=affine,
                                   track_running_stats=track_running_stats, process_group=process_group)

    @classmethod
    def convert_sync_batchnorm(cls, module, process_group=None):
        """Every ``MinkowskiBatchNorm`` of ``module`` replaced by a ``MinkowskiSyncBatchNorm`` sharing
        its parameters and running statistics. (ME's then puts the original ``BatchNorm1d`` back
        into the new layer's ``bn``, its child loop running over the old layer: not here.)"""
        out = module
        if isinstance(module, MinkowskiBatchNorm) and not isinstance(module, MinkowskiSyncBatchNorm):
            bn = module.bn
            out = MinkowskiSyncBatchNorm(bn.num_features, bn.eps, bn.momentum, bn.affine, bn.track_running_stats,
                                         process_group)
            if bn.affine:
                with torch.no_grad():
                    out.bn.weight = bn.weight
                    out.bn.bias = bn.bias
            out.bn.running_mean = bn.running_mean
            out.bn.running_var = bn.running_var
            out.bn.num_batches_tracked = bn.num_batches_tracked
            if hasattr(module, "qconfig"):
                out.bn.qconfig = module.bn.qconfig
            return out.train(module.training)  # (as torch's convert_sync_batchnorm; ME's leaves it training)
        for name, child in module.named_children():
            out.add_module(name, cls.convert_sync_batchnorm(child, process_group))
        return out


def instance_norm(input, eps: float = 1e-8) -> torch.Tensor:
    """Each batch item's features centred and scaled by ``1 / sqrt(var + eps)`` (biased variance
    over its rows): ``[N, C]``."""
    manager = input.coordinate_manager
    index = manager.origin_rows(input.coordinate_map_key)
    b = manager.size(manager.origin())
    mean = scatter_mean(input.F, index, b)
    centred = input.F - mean[index]
    var = scatter_mean(centred * centred, index, b)
    return centred * (1 / (var + eps).sqrt())[index]


class MinkowskiInstanceNormFunction:
    """``apply(in_feat, in_coords_key, glob_coords_key=None, coords_manager=None, gpooling_mode=...)``."""

    @staticmethod
    def apply(in_feat, in_coords_key, glob_coords_key=None, coords_manager=None, gpooling_mode=None):
        return instance_norm(SparseTensor._on_map(in_feat, in_coords_key, coords_manager))


class MinkowskiInstanceNorm(MinkowskiModuleBase):
    """``MinkowskiInstanceNorm(num_features)``: instance norm per batch item, ``eps = 1e-8``, then
    ``* weight + bias`` (``[1, C]`` each)."""

    def __init__(self, num_features):
        Module.__init__(self)
        self.num_features = num_features
        self.weight = nn.Parameter(torch.ones(1, num_features))
        self.bias = nn.Parameter(torch.zeros(1, num_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.weight.data.fill_(1)
        self.bias.data.zero_()

    def forward(self, input: SparseTensor) -> SparseTensor:
        require(isinstance(input, SparseTensor), f"{type(self).__name__} expects a SparseTensor")
        return _wrap(input, instance_norm(input) * self.weight + self.bias)

    def __repr__(self) -> str:
        return type(self).__name__ + f"(nchannels={self.num_features})"


class MinkowskiStableInstanceNorm(MinkowskiInstanceNorm):
    """``MinkowskiStableInstanceNorm(num_features)``: instance norm with ``eps = 1e-6`` (ME 0.5.4's
    forward still calls the 0.4 API and fails; this one runs)."""

    def __init__(self, num_features):
        super().__init__(num_features)
        self.eps = 1e-6

    def forward(self, x: SparseTensor) -> SparseTensor:
        require(isinstance(x, SparseTensor), f"{type(self).__name__} expects a SparseTensor")
        return _wrap(x, instance_norm(x, self.eps) * self.weight + self.bias)
