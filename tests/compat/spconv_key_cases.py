"""The indice_key bookkeeping of spconv networks, layer by layer: which keys each layer's output
tensor carries (``sorted(out.indice_dict)``), for the clients'-style networks and a set of single
layers (pools with keys, inverse convs on a pool's key, transposed convs, one-tap convs, tables,
sequentials). Recorded from the real spconv 2.3.8 (make_spconv_key_fixtures.py) and replayed on
sgn.compat.spconv (test_spconv.py)."""

from __future__ import annotations

import torch

from tests.compat.spconv_nets import (PartA2UNet, PillarBackbone8x, SparseUNet, VoxelBackbone8x, VoxelNeXtBackbone,
                                      VoxelResBackbone8x)

NETWORKS = {
    "second": (lambda L: VoxelBackbone8x(L, 4, 8), [41, 32, 32], 4),
    "residual": (lambda L: VoxelResBackbone8x(L, 4, 8), [41, 32, 32], 4),
    "unet": (lambda L: SparseUNet(L, 3, 8), [20, 24, 24], 3),
    "parta2": (lambda L: PartA2UNet(L, 4, 8), [41, 32, 32], 4),
    "pillar": (lambda L: PillarBackbone8x(L, 8, 8), [64, 64], 8),
    "voxelnext": (lambda L: VoxelNeXtBackbone(L, 4, 8), [41, 64, 64], 4),
}


def draw(n: int, shape, cin: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    cells = 2
    for s in shape:
        cells *= s
    flat = torch.randperm(cells, generator=g)[:n].sort().values
    cols, rest = [], flat
    for s in reversed(shape):
        cols.append(rest % s)
        rest = rest // s
    return torch.randn(n, cin, generator=g), torch.stack([rest] + cols[::-1], 1).int().contiguous()


def network_keys(L, name: str) -> list:
    """``[module class name, sorted keys]`` of every SparseConvTensor a module of the network returns,
    in call order (up to an error of spconv's CPU build, recorded as ``["ERROR", message]``)."""
    make, shape, cin = NETWORKS[name]
    net = make(L).eval()
    seen = []

    def hook(module, args, out):
        if isinstance(out, L.SparseConvTensor):
            seen.append([type(module).__name__, sorted(out.indice_dict)])

    for m in net.modules():
        m.register_forward_hook(hook)
    feats, coords = draw(1500, shape, cin)
    try:
        with torch.no_grad():
            net(L.SparseConvTensor(feats, coords, shape, 2))
    except Exception as exc:  # noqa: BLE001  (spconv's CPU build lacks some layers: where it stopped)
        seen.append(["ERROR", str(exc).splitlines()[0][:80]])
    return seen


def layer_keys(L) -> list:
    """The keys after each of a set of single layers (one lineage with branches)."""
    feats, coords = draw(800, [16, 16, 16], 4, seed=1)
    x = L.SparseConvTensor(feats, coords, [16, 16, 16], 2)
    out = []
    with torch.no_grad():
        a = L.SubMConv3d(4, 4, 3, indice_key="s", bias=False)(x)
        p = L.SparseMaxPool3d(2, 2, indice_key="p")(a)
        q = L.SparseInverseConv3d(4, 4, 2, indice_key="p", bias=False)(p)
        t = L.SparseConvTranspose3d(4, 4, 2, stride=2, indice_key="t", bias=False)(p)
        u = L.SubMConv3d(4, 4, 1, indice_key="one", bias=False)(a)
        v = L.SparseConv3d(4, 4, 3, 2, 1, indice_key="down", bias=False)(a)
        br = L.SubMConv3d(4, 4, 3, indice_key="s", bias=False)(a)
        seq = L.SparseSequential(L.SubMConv3d(4, 4, 3, indice_key="s", bias=False), torch.nn.ReLU(),
                                 L.SparseConv3d(4, 4, 3, 2, 1, indice_key="d2", bias=False))(x)
        for t_ in (x, a, p, q, t, u, v, br, L.JoinTable()([a, br]), L.AddTable()([a, br]), seq):
            out.append(sorted(t_.indice_dict))
    return out
