"""Point clouds and generator settings for the point-to-voxel tests: the cases recorded from the
real spconv 2.3.8 (tests/compat/make_spconv_voxel_fixtures.py) and replayed on sgn.compat.spconv
(tests/compat/test_spconv_voxelize.py), and a KITTI-size lidar scan for the tests and the benchmark."""

from __future__ import annotations

import math

import torch

# OpenPCDet's KITTI voxel settings (SECOND / PV-RCNN configs)
KITTI_VSIZE = [0.05, 0.05, 0.1]
KITTI_RANGE = [0.0, -40.0, -3.0, 70.4, 40.0, 1.0]


def lidar_scan(n_beams: int = 64, n_azimuth: int = 1875, seed: int = 0, dtype=torch.float32) -> torch.Tensor:
    """A spinning lidar's sweep, ``[n_beams * n_azimuth, 4]`` (x, y, z, intensity) in scan order
    (beam by beam, azimuth inside): rays from 1.73 m high onto the ground, cut short by box-shaped
    obstacles, with range noise; 64 x 1875 = 120000 points, about as many as a KITTI frame."""
    g = torch.Generator().manual_seed(seed)
    elev = torch.linspace(math.radians(-24.8), math.radians(2.0), n_beams, dtype=torch.float64)
    azim = torch.linspace(-math.pi, math.pi, n_azimuth + 1, dtype=torch.float64)[:-1]
    e, a = torch.meshgrid(elev, azim, indexing="ij")
    tan_e = torch.tan(e)
    # horizontal distance of each ray's hit: the ground 1.73 m below the sensor, 120 m at most
    dist = torch.where(e < 0, 1.73 / (-tan_e).clamp(min=1e-3), torch.full_like(e, 120.0)).clamp(max=120.0)
    for _ in range(40):  # obstacles standing on the ground: azimuth sectors with a nearer face
        a0, width, d0, height = (float(v) for v in torch.rand(4, generator=g, dtype=torch.float64))
        a0, width, d0, height = a0 * 2 * math.pi - math.pi, 0.02 + 0.15 * width, 4 + 50 * d0, 0.5 + 3 * height
        hit = ((a - a0).abs() < width) & (d0 < dist) & (d0 * tan_e < height - 1.73)
        dist = torch.where(hit, torch.full_like(dist, d0), dist)
    dist = dist + 0.02 * torch.randn(dist.shape, generator=g, dtype=torch.float64)
    pts = torch.stack([dist * torch.cos(a), dist * torch.sin(a), dist * tan_e,
                       torch.rand(dist.shape, generator=g, dtype=torch.float64)], -1).reshape(-1, 4)
    return pts.to(dtype).contiguous()


def small_cloud(n: int, ndim: int, features: int, seed: int, dtype=torch.float32, lo: float = -1.0,
                hi: float = 5.0) -> torch.Tensor:
    """``n`` random points ``[n, features]``, coordinates in ``[lo, hi)`` (part outside the ranges
    below), clustered so that voxels collect several points and the caps bite."""
    g = torch.Generator().manual_seed(seed)
    centres = torch.rand(max(1, n // 6), ndim, generator=g, dtype=torch.float64) * (hi - lo) + lo
    pick = torch.randint(0, centres.shape[0], (n,), generator=g)
    xyz = centres[pick] + 0.3 * torch.randn(n, ndim, generator=g, dtype=torch.float64)
    rest = torch.randn(n, features - ndim, generator=g, dtype=torch.float64)
    return torch.cat([xyz, rest], 1).to(dtype).contiguous()


def edge_cloud(dtype=torch.float32) -> torch.Tensor:
    """Points on the range's bounds and voxel faces, just inside and outside, NaN and infinities
    (for the 3D range ``[0, 4) x [0, 4) x [0, 2)`` in voxels of 0.1 / 0.5 / 0.25)."""
    vals = [0.0, -0.0, 1e-7, -1e-7, 0.1, 0.2, 0.3, 0.7, 3.9999998, 4.0, 4.0000005, 1.9999999, 2.0, 0.5, 1.5,
            0.25, 0.75, 3.7, 0.30000001]
    rows = []
    for i, x in enumerate(vals):
        for j, y in enumerate(vals[::3]):
            z = vals[(i + 2 * j) % len(vals)]
            rows.append([x, y, z, float(i * 100 + j)])
    rows += [[float("nan"), 1.0, 1.0, -1.0], [1.0, float("inf"), 1.0, -2.0], [1.0, 1.0, float("-inf"), -3.0],
             [1e30, 1.0, 1.0, -4.0], [-1e30, 1.0, 1.0, -5.0]]
    return torch.tensor(rows, dtype=torch.float64).to(dtype)


EDGE_VSIZE = [0.1, 0.5, 0.25]
EDGE_RANGE = [0.0, 0.0, 0.0, 4.0, 4.0, 2.0]

# name -> (ndim, vsize_xyz, coors_range_xyz, features, max_voxels, max_points, cloud maker)
GENERATOR_CASES = {
    "1d": (1, [0.5], [0.0, 4.0], 3, 100, 4, lambda: small_cloud(60, 1, 3, seed=1)),
    "2d": (2, [0.4, 0.3], [0.0, 0.0, 4.0, 3.0], 4, 200, 3, lambda: small_cloud(300, 2, 4, seed=2)),
    "3d": (3, [0.5, 0.4, 0.25], [0.0, -1.0, 0.0, 4.0, 3.0, 2.0], 4, 500, 5,
           lambda: small_cloud(1500, 3, 4, seed=3)),
    "3d_capped_voxels": (3, [0.5, 0.4, 0.25], [0.0, -1.0, 0.0, 4.0, 3.0, 2.0], 4, 37, 2,
                         lambda: small_cloud(1500, 3, 4, seed=4)),
    "3d_float64": (3, [0.5, 0.4, 0.25], [0.0, -1.0, 0.0, 4.0, 3.0, 2.0], 4, 500, 5,
                   lambda: small_cloud(1500, 3, 4, seed=5, dtype=torch.float64)),
    "3d_edges": (3, EDGE_VSIZE, EDGE_RANGE, 4, 1000, 3, lambda: edge_cloud()),
    "3d_edges_float64": (3, EDGE_VSIZE, EDGE_RANGE, 4, 1000, 3, lambda: edge_cloud(torch.float64)),
    "3d_empty": (3, [0.5, 0.4, 0.25], [0.0, -1.0, 0.0, 4.0, 3.0, 2.0], 4, 500, 5,
                 lambda: torch.zeros(0, 4)),
    "3d_none_inside": (3, [0.5, 0.4, 0.25], [0.0, -1.0, 0.0, 4.0, 3.0, 2.0], 4, 500, 5,
                       lambda: small_cloud(50, 3, 4, seed=6, lo=10.0, hi=20.0)),
    "4d": (4, [0.5, 0.5, 0.5, 1.0], [0.0, 0.0, 0.0, 0.0, 3.0, 3.0, 2.0, 3.0], 5, 400, 3,
           lambda: small_cloud(600, 4, 5, seed=7, lo=0.0, hi=3.0)),
    "kitti_scan": (3, KITTI_VSIZE, KITTI_RANGE, 4, 16000, 5, lambda: lidar_scan()),
}

# the cases whose outputs are stored whole (the others by digest)
STORED_WHOLE = [name for name in GENERATOR_CASES if name != "kitti_scan"]
