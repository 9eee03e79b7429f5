"""View transformation (FLoSP-style nearest-pixel projection, SPEC §4)."""

from __future__ import annotations

import torch
import torch.nn as nn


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
        -> [B, C, X, Y, Z] with Nf = X*Y*Z (C-order)."""
        B, T, C, Hf, Wf = feats.shape
        nf = grid[0] * grid[1] * grid[2]
        if proj_uv.shape != (B, T, nf, 2) or fov_mask.shape != (B, T, nf):
            raise ValueError(f"proj_uv {tuple(proj_uv.shape)} / fov_mask {tuple(fov_mask.shape)} do not match "
                             f"B={B}, T={T}, Nf={nf} (feature grid {tuple(grid)})")
        u = torch.div(proj_uv[..., 0], self.stride, rounding_mode="floor")
        v = torch.div(proj_uv[..., 1], self.stride, rounding_mode="floor")
        mask = fov_mask & (u >= 0) & (u < Wf) & (v >= 0) & (v < Hf)
        idx = torch.where(mask, v * Wf + u, torch.zeros_like(u))  # [B, T, Nf]
        flat = feats.reshape(B, T, C, Hf * Wf)
        maskf = mask.to(feats.dtype)
        out = feats.new_zeros(B, C, nf)
        for t in range(T):  # T <= 5: a loop keeps the gather buffer at [B, C, Nf]
            g = torch.gather(flat[:, t], 2, idx[:, t].unsqueeze(1).expand(B, C, nf))
            out = out + g * maskf[:, t].unsqueeze(1)
        hits = maskf.sum(1).clamp_min(1.0).unsqueeze(1)  # [B, 1, Nf]
        return (out / hits).reshape(B, C, *grid)
