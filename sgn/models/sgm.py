"""Semantic Guidance Module (SPEC §7): SGB on the seed voxels and the sparse semantic head."""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from sgn.sparse import SparseTensor, scatter_max, unique_coords
from sgn.models.svpn import SFE, SGFE


class SGB(nn.Module):
    """Two sparse encoder blocks (full and /2 resolution) and a linear fusion (SPEC §7.1).

    Seeds ``[N_s, C]`` at coords ``(b, x, y, z)`` on the feature grid -> ``[N_s, C]``.
    """

    def __init__(self, channels: int, grid_size: Sequence[int], scales: Sequence[int] = (2, 4, 6, 8)):
        super().__init__()
        c = channels
        self.grid_size = tuple(int(g) for g in grid_size)
        self.conv_block = SFE(c, c, 1, indice_key="sgb")
        self.proj_block = SGFE(c, c, c, scales)
        self.conv_block_down = SFE(c, c, 1, indice_key="sgb_down")
        self.proj_block_down = SGFE(c, c, c, scales)
        self.fc_out = nn.Linear(3 * c, c)

    def forward(self, feats: torch.Tensor, coords: torch.Tensor, batch_size: int) -> torch.Tensor:
        """feats [N_s, C], coords [N_s, 4] int32 (b, x, y, z) -> [N_s, C]."""
        x = SparseTensor(feats, coords, self.grid_size, batch_size, check=False)
        u1 = self.proj_block(self.conv_block(x).features, coords)
        # /2: group seeds by (b, xyz // 2), element-wise max over the group
        key = torch.cat([coords[:, :1], torch.div(coords[:, 1:], 2, rounding_mode="floor")], 1).int()
        coarse, inverse, _ = unique_coords(key)
        down, _ = scatter_max(u1, inverse, coarse.shape[0])
        coarse_shape = tuple((g + 1) // 2 for g in self.grid_size)
        xd = SparseTensor(down, coarse, coarse_shape, batch_size, check=False)
        u2 = self.proj_block_down(self.conv_block_down(xd).features, coarse)
        return self.fc_out(torch.cat([feats, u1, u2[inverse]], 1))


class _DenseBasicBlock(nn.Module):
    """Dense twin of :class:`SubMBasicBlock` (Conv3d + BatchNorm3d)."""

    def __init__(self, c: int):
        super().__init__()
        self.conv_skip = nn.Conv3d(c, c, 1, bias=False)
        self.bn_skip = nn.BatchNorm3d(c)
        self.conv1 = nn.Conv3d(c, c, 3, padding=1, bias=False)
        self.bn1 = nn.BatchNorm3d(c)
        self.conv2 = nn.Conv3d(c, c, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm3d(c)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = F.leaky_relu(self.bn1(self.conv1(x)), 0.1)
        return F.leaky_relu(self.bn_skip(self.conv_skip(x)) + self.bn2(self.conv2(h)), 0.1)


class _DenseSGFE(SGFE):
    """SGFE on every voxel of a dense grid: the group mean is an average pool of stride s."""

    def forward_dense(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, c, X, Y, Z] -> [B, c_out, X, Y, Z]."""
        size = x.shape[2:]
        feats = x.permute(0, 2, 3, 4, 1)
        h = F.relu(self.feature_reduce(feats))
        hc = h.permute(0, 4, 1, 2, 3)
        per_scale = []
        for s, fc in zip(self.scales, self.fc_list):
            k = [min(s, d) for d in size]
            g = F.avg_pool3d(hc, k, k, ceil_mode=True)
            g = F.interpolate(g, size=size, mode="nearest").permute(0, 2, 3, 4, 1)
            per_scale.append(fc(g))
        a = torch.stack(per_scale, -2)
        z = self.fc(a.sum(-2))
        alpha = torch.sigmoid(torch.stack([fc(z) for fc in self.fcs], -2))
        m = self.out_fc((a * alpha).sum(-2))
        return self.linear_output(torch.cat([h, m], -1)).permute(0, 4, 1, 2, 3)


class DenseSGB(nn.Module):
    """The "dense baseline" of the benchmark: SGB with dense 3D convs on every voxel.

    Same layers and widths as :class:`SGB` (dense BasicBlock, SGFE per voxel with
    average-pool groups, stride-2 max-pool between the two blocks, linear fusion). Used
    only to measure what sparsity saves; not part of any released model.
    """

    def __init__(self, channels: int, scales: Sequence[int] = (2, 4, 6, 8)):
        super().__init__()
        c = channels
        self.conv_block = _DenseBasicBlock(c)
        self.proj_block = _DenseSGFE(c, c, c, scales)
        self.conv_block_down = _DenseBasicBlock(c)
        self.proj_block_down = _DenseSGFE(c, c, c, scales)
        self.fc_out = nn.Conv3d(3 * c, c, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, C, X, Y, Z] -> [B, C, X, Y, Z]."""
        u1 = self.proj_block.forward_dense(self.conv_block(x))
        d = F.max_pool3d(u1, 2, 2, ceil_mode=True)
        u2 = self.proj_block_down.forward_dense(self.conv_block_down(d))
        u2 = F.interpolate(u2, size=x.shape[2:], mode="nearest")
        return self.fc_out(torch.cat([x, u1, u2], 1))
