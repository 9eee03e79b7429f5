"""Small heads: geometry guidance (SPEC §5), sparse semantic head (§7.2), mlp_prior (§8.0), output head (§8.3)."""

from __future__ import annotations

import torch
import torch.nn as nn

from sgn.models.mssp import SDB
from sgn.sparse.output_head import upsample_head


class GeometryHead(nn.Module):
    """``Conv3d(C/2 -> 1, k3)(SDB(C -> C/2, depth)(x))``: ``[B, C, X, Y, Z]`` -> occ logits ``[B, X, Y, Z]``."""

    def __init__(self, channels: int, depth: int = 1):
        super().__init__()
        self.sdb = SDB(channels, channels // 2, depth)
        self.conv = nn.Conv3d(channels // 2, 1, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(self.sdb(x))[:, 0]


class SparseSemanticHead(nn.Module):
    """``Linear(C -> K)(LayerNorm(C)(x))``: ``[N, C]`` -> ``[N, K]``."""

    def __init__(self, channels: int, num_classes: int):
        super().__init__()
        self.norm = nn.LayerNorm(channels)
        self.linear = nn.Linear(channels, num_classes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear(self.norm(x))


def mlp_prior(channels: int) -> nn.Sequential:
    """Non-seed transform ``Linear(C->C/2) - LayerNorm - LeakyReLU(0.01) - Linear(C/2->C)``."""
    return nn.Sequential(nn.Linear(channels, channels // 2), nn.LayerNorm(channels // 2), nn.LeakyReLU(0.01),
                         nn.Linear(channels // 2, channels))


class OutputHead(nn.Module):
    """Trilinear x2 (align_corners) + per-voxel LayerNorm + Linear: ``[B, c, X, Y, Z]`` -> ``[B, K, 2X, 2Y, 2Z]``."""

    def __init__(self, channels: int, num_classes: int):
        super().__init__()
        self.norm = nn.LayerNorm(channels)
        self.linear = nn.Linear(channels, num_classes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # one pass over the 1:1 grid (sgn.sparse.output_head), from channels-last features
        x = x.contiguous(memory_format=torch.channels_last_3d).permute(0, 2, 3, 4, 1)
        out = upsample_head(x, self.norm.weight, self.norm.bias, self.linear.weight, self.linear.bias, self.norm.eps)
        return out.permute(0, 4, 1, 2, 3)
