"""spconv's GPU point-to-voxel generators (``Point2VoxelGPU{1..4}d``) and ``PointToVoxel`` on a
GPU, run on the simulated CUDA kernel of ``voxelize``: bit for bit what the real spconv 2.3.8
gave on the CPU (tests/compat/data/spconv_2.3.8_voxels.pt). (spconv's own
GPU generator numbers voxels in hash-slot order; sgn's numbers them by first point on both
devices.)"""

from __future__ import annotations

import pytest
import torch

from sgn.compat.spconv import utils as su
from tests.compat.test_spconv_voxelize import CASES, GENERATOR_CASES, STORED_WHOLE, assert_bits_equal, points_of
from tests.cuda_sim import sim


@pytest.fixture
def simulated_gpu(monkeypatch):
    """The generators' device is the host, their op the simulated CUDA kernel."""
    sim.route_sparse_ops(monkeypatch)
    monkeypatch.setattr(su, "_gpu_device", lambda: torch.device("cpu"))


@pytest.mark.parametrize("case", STORED_WHOLE + ["kitti_scan"])
def test_gpu_generators_give_spconvs_cpu_outputs(simulated_gpu, case):
    ndim, vsize, crange, feats, max_v, max_p, _ = GENERATOR_CASES[case]
    pts, rec = points_of(case), CASES[case]
    gen = getattr(su, f"Point2VoxelGPU{ndim}d")(vsize, crange, feats, max_v, max_p)
    # one shuffled launch order (test_ops.py runs the kernel in every mode); a capped grid for the scan
    modes = [sim.Mode("shuffled", 5)] if case != "kitti_scan" else [sim.Mode("shuffled", 6, grid_cap=64)]
    for got in sim.in_every_mode(lambda: [t.numpy() for t in gen.point_to_voxel_hash(pts)], modes):
        for i, (ours, theirs) in enumerate(zip(got, rec["point_to_voxel"])):
            assert_bits_equal(ours, theirs, f"{case} Point2VoxelGPU{ndim}d[{i}]")


def test_gpu_empty_mean_is_the_mean_of_each_voxels_points(simulated_gpu):
    ndim, vsize, crange, feats, max_v, max_p, _ = GENERATOR_CASES["3d"]
    pts = points_of("3d")
    gen = su.Point2VoxelGPU3d(vsize, crange, feats, max_v, max_p)
    voxels, _, num = (t.torch() for t in gen.point_to_voxel_hash(pts, empty_mean=True))
    for v in range(voxels.shape[0]):
        n = int(num[v])
        mean = voxels[v, :n].sum(0) / n
        torch.testing.assert_close(voxels[v, n:], mean.expand(max_p - n, -1), rtol=1e-6, atol=1e-6)
