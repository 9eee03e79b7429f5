"""Semantic Guidance Module (SPEC §7): SGB on the seed voxels and the sparse semantic head."""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn as nn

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


class DenseSGB(nn.Module):
    """The "dense baseline" of the benchmark: SGB's layers as dense 3D convs on every voxel.

    Same channel widths (a dense BasicBlock per resolution, a stride-2 max-pool between
    them, a 1x1 fusion); SGFE's scale pooling becomes average pooling. Used only to
    measure what sparsity saves; not part of any released model.
    """

    def __init__(self, channels: int):
        super().__init__()
        c = channels

        def block() -> nn.ModuleDict:
            return nn.ModuleDict(dict(
                skip=nn.Sequential(nn.Conv3d(c, c, 1, bias=False), nn.BatchNorm3d(c)),
                main=nn.Sequential(nn.Conv3d(c, c, 3, padding=1, bias=False), nn.BatchNorm3d(c), nn.LeakyReLU(0.1),
                                   nn.Conv3d(c, c, 3, padding=1, bias=False), nn.BatchNorm3d(c)),
                proj=nn.Sequential(nn.Conv3d(c, c, 1), nn.ReLU(), nn.Conv3d(c, c, 1))))

        self.full = block()
        self.down = block()
        self.fc_out = nn.Conv3d(3 * c, c, 1)

    @staticmethod
    def _run(b: nn.ModuleDict, x: torch.Tensor) -> torch.Tensor:
        y = nn.functional.leaky_relu(b["skip"](x) + b["main"](x), 0.1)
        pooled = sum(nn.functional.interpolate(nn.functional.avg_pool3d(y, s, s, ceil_mode=True), size=y.shape[2:])
                     for s in (2, 4, 8))
        return b["proj"](y + pooled)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, C, X, Y, Z] -> [B, C, X, Y, Z]."""
        u1 = self._run(self.full, x)
        u2 = self._run(self.down, nn.functional.max_pool3d(u1, 2, 2, ceil_mode=True))
        u2 = nn.functional.interpolate(u2, size=x.shape[2:], mode="nearest")
        return self.fc_out(torch.cat([x, u1, u2], 1))
