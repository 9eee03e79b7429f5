"""Sparse Voxel Proposal Network (SPEC §6): pseudo points -> coarse occupancy + guidance features.

Pipeline: voxelise the points on the 1:1 grid (our ``unique_coords`` / ``scatter_mean``),
point MLP, SFE (submanifold BasicBlocks), SGFE(16 -> 1), sigmoid, dense [B, Z, X, Y] image,
LMSCNet-like 2D UNet down to 1:2, 3D segmentation head -> occupancy logits ``O`` and the
8-channel guidance features ``F_o`` on the feature grid.
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from sgn.configs.schema import settings
from sgn.sparse import SparseTensor, SubMConv3d, scatter_mean, unique_coords
from sgn.sparse.point_mlp import point_mlp_voxelize

# model.svpn's defaults: the config table's (sgn.configs.schema)
DEFAULTS = settings({}, "model.svpn")


# --------------------------------------------------------------------------- sparse blocks
class SubMBasicBlock(nn.Module):
    """``LReLU(BN(SubM1(x)) + BN(SubM3(LReLU(BN(SubM3(x))))))`` (SPEC §6.4); sites unchanged."""

    def __init__(self, in_channels: int, out_channels: int, indice_key: str | None = None):
        super().__init__()
        self.conv_skip = SubMConv3d(in_channels, out_channels, 1, bias=False, indice_key=f"{indice_key}_k1" if indice_key else None)
        self.bn_skip = nn.BatchNorm1d(out_channels)
        self.conv1 = SubMConv3d(in_channels, out_channels, 3, bias=False, indice_key=indice_key)
        self.bn1 = nn.BatchNorm1d(out_channels)
        self.conv2 = SubMConv3d(out_channels, out_channels, 3, bias=False, indice_key=indice_key)
        self.bn2 = nn.BatchNorm1d(out_channels)

    @staticmethod
    def _bn(bn: nn.BatchNorm1d, f: torch.Tensor) -> torch.Tensor:
        # BatchNorm1d refuses a single row in training; batch statistics of one site map it
        # to the bias (running stats are left alone). An empty tensor has nothing to normalise.
        # (In eval the running statistics serve any row count: no test of the count, which
        # a traced graph with a data-dependent count could not make.)
        if not bn.training:
            return bn(f) if not torch.compiler.is_compiling() else _batch_norm_eval(bn, f)
        if f.shape[0] == 0:
            return f
        if f.shape[0] == 1:
            return (f - f.detach()) * bn.weight + bn.bias
        return bn(f)

    def forward(self, x: SparseTensor) -> SparseTensor:
        """x: [N, c_in] at N sites -> [N, c_out] at the same sites."""
        skip = self._bn(self.bn_skip, self.conv_skip(x).features)
        h = F.leaky_relu(self._bn(self.bn1, self.conv1(x).features), 0.1)
        h = self._bn(self.bn2, self.conv2(x.replace_features(h)).features)
        return x.replace_features(F.leaky_relu(skip + h, 0.1))


def _batch_norm_eval(bn: nn.BatchNorm1d, f: torch.Tensor) -> torch.Tensor:
    """``bn(f)`` in eval, written out (x * alpha + beta, as torch's CPU kernel): torch's own op
    tests for an empty input, which a traced graph with a data-dependent row count cannot."""
    alpha = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
    return f * alpha + (bn.bias - bn.running_mean * alpha)


class SFE(nn.Module):
    """Sparse feature encoder: a stack of :class:`SubMBasicBlock`."""

    def __init__(self, in_channels: int, out_channels: int, num_blocks: int, indice_key: str):
        super().__init__()
        chans = [in_channels] + [out_channels] * num_blocks
        self.blocks = nn.ModuleList(SubMBasicBlock(chans[i], chans[i + 1], indice_key) for i in range(num_blocks))

    def forward(self, x: SparseTensor) -> SparseTensor:
        for block in self.blocks:
            x = block(x)
        return x


def group_by_scale(coords: torch.Tensor, scale: int) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Group sites by (b, floor(xyz / scale)): returns (unique group coords [U, 4], inverse [N], U)."""
    key = torch.cat([coords[:, :1], torch.div(coords[:, 1:], scale, rounding_mode="floor")], 1).int()
    uniq, inverse, _ = unique_coords(key)
    return uniq, inverse, uniq.shape[0]


class SGFE(nn.Module):
    """Sparse geometry feature encoder (SPEC §6.4), ``[N, c_in]`` + coords -> ``[N, c_out]``.

    Child names equal the reference's; ``scale_selection`` is built (it is counted in the
    paper's parameter totals) but never run, and is frozen.
    """

    def __init__(self, in_channels: int, out_channels: int, reduce_channels: int | None = None,
                 scales: Sequence[int] = (2, 4, 6, 8)):
        super().__init__()
        r = reduce_channels or in_channels
        h = r // 2
        self.scales = tuple(int(s) for s in scales)
        self.feature_reduce = nn.Linear(in_channels, r)
        self.fc_list = nn.ModuleList(nn.Sequential(nn.Linear(r, h), nn.ReLU()) for _ in self.scales)
        self.fcs = nn.ModuleList(nn.Sequential(nn.Linear(h, h)) for _ in self.scales)
        self.scale_selection = nn.Sequential(nn.Linear(len(self.scales) * h, r), nn.ReLU())
        self.scale_selection.requires_grad_(False)
        self.fc = nn.Sequential(nn.Linear(h, h, bias=False), nn.ReLU())
        self.out_fc = nn.Linear(h, r, bias=False)
        self.linear_output = nn.Sequential(nn.Linear(2 * r, r, bias=False), nn.ReLU(), nn.Linear(r, out_channels))

    def forward(self, feats: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
        """feats [N, c_in], coords [N, 4] int (b, x, y, z) -> [N, c_out]."""
        h = F.relu(self.feature_reduce(feats))
        per_scale = []
        for s, fc in zip(self.scales, self.fc_list):
            _, inverse, n_groups = group_by_scale(coords, s)
            per_scale.append(fc(scatter_mean(h, inverse, n_groups))[inverse])
        a = torch.stack(per_scale, 1)  # [N, S, r/2]
        z = self.fc(a.sum(1))
        alpha = torch.sigmoid(torch.stack([fc(z) for fc in self.fcs], 1))
        m = self.out_fc((a * alpha).sum(1))
        return self.linear_output(torch.cat([h, m], 1))


# --------------------------------------------------------------------------- dense parts
def _conv_relu(cin: int, cout: int) -> list[nn.Module]:
    return [nn.Conv2d(cin, cout, 3, padding=1), nn.ReLU()]


class UNet2D(nn.Module):
    """LMSCNet-like 2D UNet (SPEC §6.5) on the BEV image with height slices as channels.

    ``f`` = number of height slices of the 1:1 grid (32); widths f, 1.5f, 2f, 2.5f; outputs
    f/8, f/4, f/2 slices at 1:8, 1:4, 1:2. Sequential indices follow the reference's
    ``Encoder_block*`` (conv at 0, 2 in block 1; max-pool at 0, convs at 1, 3 in blocks 2-4).
    A height not divisible by 8 (NYU: 36) floors the 1:8 and 1:4 widths (4, 9); a BEV side not
    divisible by 8 (NYU: 60) is zero-padded (= empty) to the next multiple and the output cropped.
    """

    def __init__(self, f: int = 32):
        super().__init__()
        if f % 2 or f < 8:
            raise ValueError(f"the SVPN UNet needs an even grid height of at least 8, got {f}")
        c1, c2, c3, c4 = f, int(f * 1.5), f * 2, int(f * 2.5)
        o8, o4, o2 = f // 8, f // 4, f // 2
        self.enc1 = nn.Sequential(*_conv_relu(f, c1), *_conv_relu(c1, c1))
        self.enc2 = nn.Sequential(nn.MaxPool2d(2), *_conv_relu(c1, c2), *_conv_relu(c2, c2))
        self.enc3 = nn.Sequential(nn.MaxPool2d(2), *_conv_relu(c2, c3), *_conv_relu(c3, c3))
        self.enc4 = nn.Sequential(nn.MaxPool2d(2), *_conv_relu(c3, c4), *_conv_relu(c4, c4))
        self.out_1_8 = nn.Conv2d(c4, o8, 3, padding=1)
        self.up_1_8_to_1_4 = nn.ConvTranspose2d(o8, o8, 6, 2, 2)
        self.dec_1_4 = nn.Conv2d(o8 + c3, c3, 3, padding=1)
        self.out_1_4 = nn.Conv2d(c3, o4, 3, padding=1)
        self.up_1_4_to_1_2 = nn.ConvTranspose2d(o4, o4, 6, 2, 2)
        self.up_1_8_to_1_2 = nn.ConvTranspose2d(o8, o8, 4, 4, 0)
        self.dec_1_2 = nn.Conv2d(o4 + c2 + o8, c2, 3, padding=1)
        self.out_1_2 = nn.Conv2d(c2, o2, 3, padding=1)
        # Built by the reference ("to 1:1"), never run; kept frozen for the parameter count.
        self.up_1_8_to_1_1 = nn.ConvTranspose2d(o8, o8, 8, 8, 0)
        self.up_1_4_to_1_1 = nn.ConvTranspose2d(o4, o4, 4, 4, 0)
        self.up_1_8_to_1_1.requires_grad_(False)
        self.up_1_4_to_1_1.requires_grad_(False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, f, X, Y] -> [B, f/2, X/2, Y/2]."""
        X, Y = x.shape[-2:]
        if X % 8 or Y % 8:
            x = F.pad(x, (0, -Y % 8, 0, -X % 8))
        s1 = self.enc1(x)
        s2 = self.enc2(s1)
        s4 = self.enc3(s2)
        s8 = self.enc4(s4)
        o8 = self.out_1_8(s8)
        h = F.relu(self.dec_1_4(torch.cat([self.up_1_8_to_1_4(o8), s4], 1)))
        o4 = self.out_1_4(h)
        h = torch.cat([self.up_1_4_to_1_2(o4), s2, self.up_1_8_to_1_2(o8)], 1)
        return self.out_1_2(F.relu(self.dec_1_2(h)))[..., : X // 2, : Y // 2]


class SegHead3D(nn.Module):
    """3D segmentation head with guidance output (SPEC §6.6); names follow the reference.

    The reference convolves the volume in (z, x, y) axis order and its kernels are stored so.
    We run the same convolutions in (x, y, z) order with the kernels permuted on the fly
    (identical result): PyTorch's CPU conv picks its slow native path for a batch of one
    whose leading dims are small (8 channels x 16 slices), and 20x faster oneDNN otherwise.
    """

    def __init__(self, channels: int = 8, guidance_channels: int = 8, dilations: Sequence[int] = (1, 2, 3)):
        super().__init__()
        c = channels
        self.dilations = tuple(dilations)
        self.conv0 = nn.Conv3d(1, c, 3, padding=1)
        self.conv1 = nn.ModuleList(nn.Conv3d(c, c, 3, padding=d, dilation=d, bias=False) for d in dilations)
        self.bn1 = nn.ModuleList(nn.BatchNorm3d(c) for _ in dilations)
        self.conv2 = nn.ModuleList(nn.Conv3d(c, c, 3, padding=d, dilation=d, bias=False) for d in dilations)
        self.bn2 = nn.ModuleList(nn.BatchNorm3d(c) for _ in dilations)
        self.guidance_layer = nn.Sequential(nn.Conv3d(c, guidance_channels, 3, padding=1),
                                            nn.BatchNorm3d(guidance_channels), nn.ReLU())
        self.conv_classes = nn.Conv3d(c, 1, 3, padding=1)

    @staticmethod
    def _conv_xyz(conv: nn.Conv3d, x: torch.Tensor) -> torch.Tensor:
        """``conv`` (kernel axes z, x, y) applied to x in (x, y, z) layout."""
        w = conv.weight.permute(0, 1, 3, 4, 2)
        return F.conv3d(x, w, conv.bias, 1, conv.padding, conv.dilation)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x [B, Zf, Xf, Yf] -> (occupancy logits [B, Xf, Yf, Zf], guidance [B, 8, Xf, Yf, Zf])."""
        x = F.relu(self._conv_xyz(self.conv0, x.permute(0, 2, 3, 1).unsqueeze(1)))
        y = None
        for c1, b1, c2, b2 in zip(self.conv1, self.bn1, self.conv2, self.bn2):
            t = b2(self._conv_xyz(c2, F.relu(b1(self._conv_xyz(c1, x)))))
            y = t if y is None else y + t
        x = F.relu(x + y)
        # the guidance conv and the occupancy conv read the same x with the same 3x3x3 window:
        # one conv with both outputs (torch's single-output conv3d takes its slow path)
        g = self.guidance_layer
        w = torch.cat([g[0].weight, self.conv_classes.weight]).permute(0, 1, 3, 4, 2)
        b = torch.cat([g[0].bias, self.conv_classes.bias])
        both = F.conv3d(x, w, b, 1, 1)
        n = g[0].out_channels
        return both[:, n], g[2](g[1](both[:, :n]))


# --------------------------------------------------------------------------- SVPN
class PointVoxelizer(nn.Module):
    """Voxelisation + point MLP (SPEC §6.3): points -> SparseTensor of [N_v, 16] voxel features."""

    def __init__(self, grid_size: Sequence[int], voxel_size: float, origin: Sequence[float], channels: int = 16):
        super().__init__()
        self.grid_size = tuple(int(g) for g in grid_size)
        self.voxel_size = float(voxel_size)
        lo = torch.tensor([float(o) for o in origin], dtype=torch.float32)
        hi = lo + torch.tensor(self.grid_size, dtype=torch.float32) * self.voxel_size
        self.register_buffer("lower", lo, persistent=False)
        self.register_buffer("upper", hi, persistent=False)
        self.point_mlp = nn.Sequential(nn.Linear(9, channels), nn.LayerNorm(channels), nn.ReLU(),
                                       nn.Linear(channels, channels))

    def forward(self, points: torch.Tensor, points_batch: torch.Tensor, batch_size: int) -> SparseTensor:
        """points [P, 3] float, points_batch [P] int64 -> SparseTensor [N_v, 16] on the 1:1 grid."""
        points = points.to(self.lower.dtype)
        lin1, norm, _, lin2 = self.point_mlp
        # voxels, and per voxel the mean of relu(norm(lin1(...))) over its points: one pass on the
        # CPU at inference (sgn.sparse.point_mlp), the op-by-op form where gradients flow
        uniq, h = point_mlp_voxelize(points, points_batch, self.lower, self.upper, self.grid_size, batch_size,
                                     self.voxel_size, 1e-4, lin1.weight, lin1.bias, norm.weight, norm.bias, norm.eps)
        # the MLP's last Linear commutes with the voxel mean (every voxel holds a point), so it
        # runs on the N_v means instead of the P points: one [P, 16] pass fewer
        return SparseTensor(lin2(h), uniq, self.grid_size, batch_size, check=False)


class SVPN(nn.Module):
    """Pseudo points -> (occupancy logits O [B, Xf, Yf, Zf], guidance F_o [B, 8, Xf, Yf, Zf])."""

    def __init__(self, grid_size: Sequence[int], voxel_size: float, origin: Sequence[float],
                 point_channels: int = DEFAULTS["point_channels"], sfe_blocks: int = DEFAULTS["sfe_blocks"],
                 guidance_channels: int = DEFAULTS["guidance_channels"],
                 scales: Sequence[int] = tuple(DEFAULTS["scales"])):
        super().__init__()
        self.grid_size = tuple(int(g) for g in grid_size)
        self.voxelizer = PointVoxelizer(grid_size, voxel_size, origin, point_channels)
        self.sfe = SFE(point_channels, point_channels, sfe_blocks, indice_key="svpn")
        self.sgfe = SGFE(point_channels, 1, point_channels, scales)
        self.unet = UNet2D(self.grid_size[2])
        self.seg_head = SegHead3D(8, guidance_channels)

    def forward(self, points: torch.Tensor, points_batch: torch.Tensor, batch_size: int) -> tuple[torch.Tensor, torch.Tensor]:
        vox = self.voxelizer(points, points_batch, batch_size)
        vox = self.sfe(vox)
        prob = torch.sigmoid(self.sgfe(vox.features, vox.coords))
        grid = vox.replace_features(prob).dense()[:, 0]  # [B, X, Y, Z], 0 at empty voxels
        bev = self.unet(grid.permute(0, 3, 1, 2))  # [B, Zf, Xf, Yf]
        return self.seg_head(bev)
