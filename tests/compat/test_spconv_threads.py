"""The detector backbones of benchmarks/bench_backbones.py (among them the four networks that
tests/compat/test_spconv_export.py deploys) over sgn.compat.spconv give the same
bits at one and two threads: the output, the input gradient and every sparse conv's weight
gradient (eval mode: the BatchNorm layers are torch's there, whose weight gradients sum over rows
in a thread-dependent order, so those agree to float32 noise). In training mode a BatchNorm1d in a
``SparseSequential`` runs sgn's fused BatchNorm + ReLU (sgn.sparse.batch_norm), whose sums do not
depend on the thread count: the networks whose every BatchNorm is in one (not called by the
network itself, as the residual blocks' ``self.bn1(out.features)`` is) train to the same bits,
batch statistics and running buffers included."""

from __future__ import annotations

import pytest
import torch
from torch import nn

import sgn.compat.spconv as spconv
from tests.compat.spconv_nets import (PartA2UNet, PillarBackbone8x, VoxelBackbone8x, VoxelNeXtBackbone,
                                      VoxelResBackbone8x, fill_parameters)

# name -> (network, spatial shape, input channels); the benchmark's channel plans at half width
# (its CenterPoint encoder is second_res's network on another grid)
NETS = {
    "second": (lambda L: VoxelBackbone8x(L, 4, 8), [41, 48, 48], 4),
    "second_res": (lambda L: VoxelResBackbone8x(L, 4, 8), [41, 48, 48], 4),
    "voxelnext": (lambda L: VoxelNeXtBackbone(L, 5, 8), [41, 48, 48], 5),
    "parta2": (lambda L: PartA2UNet(L, 4, 8), [41, 48, 48], 4),
    "pillar": (lambda L: PillarBackbone8x(L, 16, 8), [64, 64], 16),
}


def surface_voxels(shape, channels: int, n: int, seed: int):
    """About ``n`` voxels of two samples in clusters along a plane (neighbours, as a scan's)."""
    g = torch.Generator().manual_seed(seed)
    centres = torch.stack([torch.randint(0, s, (n // 20,), generator=g) for s in shape], 1)
    if len(shape) == 3:
        centres[:, 0] = torch.randint(0, 6, (n // 20,), generator=g)  # near the ground
    pts = centres.repeat_interleave(20, 0) + torch.randint(-2, 3, (n // 20 * 20, len(shape)), generator=g)
    pts = torch.minimum(pts.clamp_min(0), torch.tensor(shape) - 1)
    b = torch.randint(0, 2, (pts.shape[0], 1), generator=g)
    coords = torch.unique(torch.cat([b, pts], 1), dim=0).int().contiguous()
    return torch.randn(coords.shape[0], channels, generator=g), coords


def run_at_one_and_two_threads(name: str, training: bool, steps: int) -> tuple[dict, dict]:
    """Network ``name`` built at one thread and at two, ``steps`` forward + backward steps each (in
    training or eval mode; the gradients accumulate): per thread count, the last output, its input
    gradient, every parameter gradient and every buffer."""
    make, shape, cin = NETS[name]
    feats, coords = surface_voxels(shape, cin, 3000, seed=len(name))
    prev = torch.get_num_threads()
    results = []
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            net = make(spconv)
            fill_parameters(net, seed=3)
            net.train(training)
            for _ in range(steps):
                f = feats.clone().requires_grad_(True)
                out = net(spconv.SparseConvTensor(f, coords, shape, 2))
                out = out[0] if isinstance(out, tuple) else (out if isinstance(out, torch.Tensor) else out.features)
                out.backward(torch.ones_like(out).cumsum(0) % 3)
            results.append({"output": out.detach(), "input grad": f.grad,
                            **{n: p.grad for n, p in net.named_parameters()}, **dict(net.named_buffers())})
    finally:
        torch.set_num_threads(prev)
    return results[0], results[1]


@pytest.mark.parametrize("name", list(NETS))
def test_backbone_is_bit_identical_at_one_and_two_threads(name):
    one, two = run_at_one_and_two_threads(name, training=False, steps=1)
    assert one["output"].abs().sum() > 0 and one["input grad"].abs().sum() > 0
    # eval mode: every BatchNorm is torch's
    torch_norms = {n for n, m in NETS[name][0](spconv).named_modules() if isinstance(m, nn.BatchNorm1d)}
    for key in one:
        if key.rsplit(".", 1)[0] in torch_norms:
            assert (one[key] - two[key]).abs().max() <= 1e-5 * one[key].abs().max() + 1e-6, key
        else:
            assert torch.equal(one[key], two[key]), key


def torch_batch_norms(net: nn.Module) -> set[str]:
    """The BatchNorm1d layers the network calls itself (not from a SparseSequential)."""
    inside = {f"{name}.{child}" if name else child for name, m in net.named_modules()
              if isinstance(m, spconv.SparseSequential) for child, _ in m.named_children()}
    return {n for n, m in net.named_modules() if isinstance(m, nn.BatchNorm1d) and n not in inside}


@pytest.mark.parametrize("name", [n for n in NETS if not torch_batch_norms(NETS[n][0](spconv))])
def test_backbone_trains_bit_identically_at_one_and_two_threads(name):
    """Training mode, where every BatchNorm is in a SparseSequential: the output, every gradient
    and every running buffer after two steps are the same bits at one and two threads."""
    one, two = run_at_one_and_two_threads(name, training=True, steps=2)
    assert one["output"].abs().sum() > 0
    for key in one:
        assert torch.equal(one[key], two[key]), key
