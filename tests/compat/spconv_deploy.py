"""Four spconv-style networks (tests/compat/spconv_nets.py) as their users deploy them: a wrapper
``forward(voxel_features, voxel_coords) -> x.dense()`` over the unchanged network, ``torch.export``
with a dynamic voxel count, an AOTInductor package. Shared by tests/compat/test_spconv_export.py,
which runs ``python -m tests.compat.spconv_deploy NAME OUT_DIR`` to make each network's package in
a process of its own (two at a time)."""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from torch import nn
from torch.export import Dim

import sgn
import sgn.compat.spconv as spconv
from tests.compat.spconv_nets import PartA2UNet, PillarBackbone8x, VoxelBackbone8x, VoxelResBackbone8x, fill_parameters

# name -> (network over a namespace of layers, spatial shape (zyx / yx), input channels)
NETWORKS = {
    "second": (lambda L: VoxelBackbone8x(L, 4, 8), [41, 40, 40], 4),
    "centerpoint": (lambda L: VoxelResBackbone8x(L, 4, 8), [41, 40, 40], 4),
    "unet": (lambda L: PartA2UNet(L, 4, 8), [41, 40, 40], 4),
    "pillar": (lambda L: PillarBackbone8x(L, 8, 8), [64, 64], 8),
}
BATCH = 2


class Deploy(nn.Module):
    """What a user writes to deploy a spconv network: the voxels in, the dense map (or, for a
    segmentation U-Net, the per-voxel features) out."""

    def __init__(self, net: nn.Module, spatial_shape, batch_size: int):
        super().__init__()
        self.net = net
        self.spatial_shape = list(spatial_shape)
        self.batch_size = batch_size

    def forward(self, voxel_features: torch.Tensor, voxel_coords: torch.Tensor) -> torch.Tensor:
        x = spconv.SparseConvTensor(voxel_features, voxel_coords, self.spatial_shape, self.batch_size)
        out = self.net(x)
        return out.dense() if isinstance(out, spconv.SparseConvTensor) and out.spatial_shape != self.spatial_shape \
            else (out.features if isinstance(out, spconv.SparseConvTensor) else out)


def build(name: str) -> Deploy:
    """The network ``name`` with fixed weights and BatchNorm statistics, in eval mode."""
    make, shape, _ = NETWORKS[name]
    net = make(spconv)
    fill_parameters(net, seed=len(name))
    g = torch.Generator().manual_seed(1)
    for m in net.modules():
        if isinstance(m, nn.BatchNorm1d):
            m.running_mean.copy_(0.1 * torch.randn(m.num_features, generator=g))
            m.running_var.copy_(1 + 0.2 * torch.rand(m.num_features, generator=g))
    return Deploy(net, shape, BATCH).eval()


def voxels(name: str, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` distinct voxels of the network's grid, in a random order (as a voxeliser gives them):
    features ``[n, C]``, coords ``[n, 1 + ndim]`` int32 ``(b, *spatial)``."""
    _, shape, cin = NETWORKS[name]
    g = torch.Generator().manual_seed(seed)
    cells = BATCH
    for s in shape:
        cells *= s
    flat = torch.randperm(cells, generator=g)[:n]
    cols, rest = [], flat
    for s in reversed(shape):
        cols.append(rest % s)
        rest = rest // s
    coords = torch.stack([rest] + cols[::-1], 1).int().contiguous()
    return torch.randn(n, cin, generator=g), coords


def export(model: Deploy, example: tuple[torch.Tensor, torch.Tensor]) -> torch.export.ExportedProgram:
    """``torch.export`` with the voxel count dynamic (one voxel or more)."""
    count = Dim("voxels", min=1, max=1 << 22)
    with torch.no_grad():
        return torch.export.export(model, example, dynamic_shapes=({0: count}, {0: count}), strict=False)


def package(ep: torch.export.ExportedProgram, path: Path, name: str) -> Path:
    """The AOTInductor package, with the metadata sgn_run prints."""
    meta = {"config_name": name, "sgn_version": sgn.__version__, "torch_version": torch.__version__}
    torch._inductor.aoti_compile_and_package(ep, package_path=str(path),
                                             inductor_configs={"aot_inductor.metadata": meta})
    return path


if __name__ == "__main__":
    name, out = sys.argv[1], Path(sys.argv[2])
    model = build(name)
    package(export(model, voxels(name, 3000, seed=0)), out / f"{name}.pt2", name)
