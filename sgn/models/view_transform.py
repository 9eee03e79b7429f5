"""View transformation (FLoSP-style nearest-pixel projection, SPEC §4)."""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F


class FLoSP(nn.Module):
    """Gather 2D features at the precomputed pixel of every feature voxel, averaged over frames.

    The pixel indices come from the data pipeline (``proj_uv``, ``fov_mask``); nothing is
    computed with numpy here. Out-of-view voxels read zero; a voxel seen by several frames
    takes the mean over the frames that see it (SPEC §4.2).
    """

    def __init__(self, stride: int = 16):
        super().__init__()
        self.stride = stride

    def forward(self, feats: torch.Tensor, proj_uv: torch.Tensor, fov_mask: torch.Tensor,
                grid: tuple[int, int, int]) -> torch.Tensor:
        """feats [B, T, C, Hf, Wf], proj_uv [B, T, Nf, 2] int64 (u, v), fov_mask [B, T, Nf] bool
        -> [B, C, X, Y, Z] with Nf = X*Y*Z (C-order), in channels-last 3D memory format."""
        B, T, C, Hf, Wf = feats.shape
        nf = grid[0] * grid[1] * grid[2]
        if proj_uv.shape != (B, T, nf, 2) or fov_mask.shape != (B, T, nf):
            raise ValueError(f"proj_uv {tuple(proj_uv.shape)} / fov_mask {tuple(fov_mask.shape)} do not match "
                             f"B={B}, T={T}, Nf={nf} (feature grid {tuple(grid)})")
        u = torch.div(proj_uv[..., 0], self.stride, rounding_mode="floor")
        v = torch.div(proj_uv[..., 1], self.stride, rounding_mode="floor")
        mask = fov_mask & (u >= 0) & (u < Wf) & (v >= 0) & (v < Hf)
        # One table of every frame's pixel features, [B*T*Hf*Wf + 1, C], its last row zero; a
        # voxel is a bag of T rows (its pixel in each frame, or the zero row where out of view),
        # summed in frame order by embedding_bag: the gather-and-add of the frames in one pass
        # over contiguous rows (6x faster on CPU than gathering [B, C, Nf] per frame; the same sums).
        zero_row = B * T * Hf * Wf
        base = (torch.arange(B * T, device=feats.device) * (Hf * Wf)).view(B, T, 1)
        idx = torch.where(mask, base + v * Wf + u, torch.full_like(u, zero_row))  # [B, T, Nf]
        table = torch.cat([feats.permute(0, 1, 3, 4, 2).reshape(zero_row, C), feats.new_zeros(1, C)])
        summed = F.embedding_bag(idx.permute(0, 2, 1).reshape(B * nf, T), table, mode="sum")  # [B*Nf, C]
        hits = mask.sum(1).clamp_min(1).to(feats.dtype).reshape(B * nf, 1)
        # [B, X, Y, Z, C] seen as [B, C, X, Y, Z]: channels-last 3D, which the 3D convs after it prefer
        return (summed / hits).view(B, *grid, C).permute(0, 4, 1, 2, 3)
