"""The SVPN's fused point voxeliser (sgn.sparse.point_mlp, the CPU kernel point_mlp_voxelize):
its voxels are the op-by-op form's bit for bit, its features the op-by-op form's (and the torch
reference's) to float32 noise, the same at any thread count; empty inputs; it refuses a point
outside the batch; with gradients it is the op-by-op form."""

from __future__ import annotations

import pytest
import torch

from sgn.sparse import ops, reference
from sgn.sparse.point_mlp import point_mlp_voxelize, point_mlp_voxelize_ops

pytest.importorskip("sgn._C")

GRID, VOXEL = [32, 24, 8], 0.25
LOWER = torch.tensor([0.0, -3.0, -1.0])
UPPER = LOWER + torch.tensor(GRID, dtype=torch.float32) * VOXEL


def scene(n: int, batch: int, seed: int):
    """Points clustered on a few surfaces (many per voxel) and some outside the box."""
    g = torch.Generator().manual_seed(seed)
    base = torch.rand(n // 8, 3, generator=g) * (UPPER - LOWER) + LOWER
    pts = (base.repeat_interleave(8, 0) + 0.05 * torch.randn(n // 8 * 8, 3, generator=g)).contiguous()
    pts[:5] = UPPER + 1  # outside
    pts[5] = LOWER  # on the face: outside the 1e-4 margin
    return pts, torch.randint(0, batch, (pts.shape[0],), generator=g).sort().values


def params(C: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(C, 9, generator=g), torch.randn(C, generator=g), 1 + 0.1 * torch.randn(C, generator=g),
            0.1 * torch.randn(C, generator=g))


@pytest.mark.parametrize("C", [16, 5])
def test_fused_voxeliser_equals_the_op_by_op_form(C):
    pts, pb = scene(4000, 2, seed=C)
    p = params(C)
    with torch.no_grad():
        coords, feats = point_mlp_voxelize(pts, pb, LOWER, UPPER, GRID, 2, VOXEL, 1e-4, *p)
    ref_coords, ref_feats = point_mlp_voxelize_ops(pts, pb, LOWER, UPPER, GRID, VOXEL, 1e-4, *p, 1e-5)
    torch_coords, torch_feats = reference.point_mlp_voxelize(pts, pb, LOWER, UPPER, GRID, 2, VOXEL, 1e-4, *p, 1e-5)
    assert coords.shape[0] > 100 and torch.equal(coords, ref_coords) and torch.equal(coords, torch_coords)
    torch.testing.assert_close(feats, ref_feats.detach(), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(torch_feats, ref_feats.detach(), rtol=1e-5, atol=1e-5)


def test_fused_voxeliser_is_bit_identical_for_any_thread_count():
    pts, pb = scene(20000, 2, seed=5)
    p = params(16)
    prev = torch.get_num_threads()
    outs = []
    try:
        for threads in (1, 2, 3):
            torch.set_num_threads(threads)
            with torch.no_grad():
                outs.append(point_mlp_voxelize(pts, pb, LOWER, UPPER, GRID, 2, VOXEL, 1e-4, *p))
    finally:
        torch.set_num_threads(prev)
    for c, f in outs[1:]:
        assert torch.equal(c, outs[0][0]) and torch.equal(f, outs[0][1])


def test_fused_voxeliser_with_no_points_inside_and_a_point_outside_the_batch():
    p = params(16)
    with torch.no_grad():
        coords, feats = point_mlp_voxelize(UPPER[None] + 1, torch.zeros(1, dtype=torch.long), LOWER, UPPER, GRID,
                                           1, VOXEL, 1e-4, *p)
        assert coords.shape == (0, 4) and feats.shape == (0, 16)
        coords, feats = point_mlp_voxelize(torch.zeros(0, 3), torch.zeros(0, dtype=torch.long), LOWER, UPPER, GRID,
                                           1, VOXEL, 1e-4, *p)
        assert coords.shape == (0, 4) and feats.shape == (0, 16)
        with pytest.raises(RuntimeError, match=r"points_batch\[0\] = 3 is outside \[0, batch_size = 2\)"):
            ops.point_mlp_voxelize((LOWER + 1)[None].contiguous(), torch.tensor([3]), LOWER, UPPER, GRID, 2,
                                   VOXEL, 1e-4, *p, 1e-5)


def test_gradients_take_the_op_by_op_form():
    pts, pb = scene(2000, 1, seed=7)
    p = [t.requires_grad_() for t in params(16)]
    coords, feats = point_mlp_voxelize(pts, pb, LOWER, UPPER, GRID, 1, VOXEL, 1e-4, *p)
    assert feats.requires_grad
    feats.sum().backward()
    assert all(t.grad is not None and t.grad.abs().sum() > 0 for t in p)
