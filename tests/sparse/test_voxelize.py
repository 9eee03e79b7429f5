"""``sgn.sparse.voxelize`` (the ``voxelize`` op) against a brute-force oracle written from the
definition, on every backend (the C++ CPU kernel, the torch reference, the CUDA kernel in the
simulation): random clouds in 1-4 dims, float32 / float64, both caps, the empty-slot mean, empty
input; the same bits for any thread count; clear errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import sgn.sparse as sp
from sgn.sparse.voxelize import grid_shape, voxelize
from tests.compat.voxel_cases import edge_cloud, lidar_scan, small_cloud


def brute_force(points: torch.Tensor, vsize, prange, max_p: int, max_v, empty_mean: bool, zyx: bool):
    """The definition, one point at a time, in numpy (float32 constants, the points' precision)."""
    d = len(vsize)
    pts = points.cpu().numpy()
    T = pts.dtype.type
    axes = list(range(d))[::-1] if zyx else list(range(d))
    shape = grid_shape(vsize, prange)
    size = [T(np.float32(vsize[j])) for j in axes]
    lo = [T(np.float32(prange[j])) for j in axes]
    grid = [shape[j] for j in axes]
    cap = pts.shape[0] if max_v is None else max_v
    index, coords, members = {}, [], []
    point_voxel = np.full(pts.shape[0], -1, np.int64)
    for i, p in enumerate(pts):
        cell = []
        for j in range(d):
            q = np.floor((p[axes[j]] - lo[j]) / size[j])
            if not (q >= 0 and q < grid[j]):
                break
            cell.append(int(q))
        if len(cell) < d:
            continue
        key = tuple(cell)
        if key not in index:
            if len(coords) >= cap:
                continue
            index[key] = len(coords)
            coords.append(cell)
            members.append([])
        point_voxel[i] = index[key]
        members[index[key]].append(i)
    m, c = len(coords), pts.shape[1]
    voxels = np.zeros((m, max_p, c), pts.dtype)
    num = np.array([min(len(ms), max_p) for ms in members], np.int32)
    for v, ms in enumerate(members):
        for slot, i in enumerate(ms[:max_p]):
            voxels[v, slot] = pts[i]
        if empty_mean and num[v]:
            s = voxels[v, 0].copy()
            for j in range(1, num[v]):
                s += voxels[v, j]
            voxels[v, num[v]:] = s / T(num[v])
    return voxels, np.array(coords, np.int32).reshape(m, d), num, point_voxel


def assert_same(got, want):
    for name, a, b in zip(("voxels", "coords", "num_points", "point_voxel"), got, want):
        a = a.cpu().numpy()
        assert a.shape == b.shape and a.dtype == b.dtype, f"{name}: {a.dtype} {a.shape} vs {b.dtype} {b.shape}"
        assert np.array_equal(a.view(np.uint8), np.ascontiguousarray(b).view(np.uint8)), f"{name} differs"


CASES = [  # (ndim, voxel size, range, max points, max voxels, empty mean, zyx, n points, dtype)
    (1, [0.5], [0.0, 4.0], 4, None, False, False, 80, torch.float32),
    (2, [0.4, 0.3], [0.0, 0.0, 4.0, 3.0], 3, 30, True, True, 400, torch.float64),
    (3, [0.5, 0.4, 0.25], [0.0, -1.0, 0.0, 4.0, 3.0, 2.0], 5, None, False, False, 2000, torch.float32),
    (3, [0.5, 0.4, 0.25], [0.0, -1.0, 0.0, 4.0, 3.0, 2.0], 2, 40, True, True, 2000, torch.float32),
    (3, [0.3, 0.3, 0.3], [-1.0, -1.0, -1.0, 5.0, 5.0, 5.0], 1, None, True, False, 3000, torch.float64),
    (4, [0.5, 0.5, 0.5, 1.0], [0.0, 0.0, 0.0, 0.0, 3.0, 3.0, 2.0, 3.0], 3, 100, True, True, 800, torch.float32),
    (3, [0.5, 0.4, 0.25], [0.0, -1.0, 0.0, 4.0, 3.0, 2.0], 5, 10, False, True, 0, torch.float32),
]


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}d-p{c[3]}-v{c[4]}-mean{int(c[5])}-n{c[7]}-{c[8]}")
def test_voxelize_equals_the_definition_point_by_point(backend, case):
    d, vsize, prange, max_p, max_v, mean, zyx, n, dtype = case
    pts = small_cloud(max(n, 1), d, d + 2, seed=n + d, dtype=dtype)[:n].to(torch.get_default_device())
    got = voxelize(pts, vsize, prange, max_p, max_v, empty_mean=mean, axes_order="zyx" if zyx else "xyz")
    assert_same(got, brute_force(pts, vsize, prange, max_p, max_v, mean, zyx))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=str)
def test_voxelize_bounds_nan_and_infinities(backend, dtype):
    """Points on the lower bound are in, on (or rounding onto) the upper bound out; NaN and
    infinite coordinates are dropped; -0.0 is kept bit for bit."""
    pts = edge_cloud(dtype).to(torch.get_default_device())
    vsize, prange = [0.1, 0.5, 0.25], [0.0, 0.0, 0.0, 4.0, 4.0, 2.0]
    got = voxelize(pts, vsize, prange, 3, None, axes_order="zyx")
    assert_same(got, brute_force(pts, vsize, prange, 3, None, False, True))
    ids = got.point_voxel.cpu()
    assert bool((ids[-5:] == -1).all())  # NaN, +-inf, +-1e30


def test_voxel_dtype_stores_float64_points_rounded_once():
    pts = small_cloud(500, 3, 4, seed=3, dtype=torch.float64)
    a = voxelize(pts, [0.5, 0.4, 0.25], [0, -1, 0, 4, 3, 2], 4, voxel_dtype=torch.float32)
    b = voxelize(pts, [0.5, 0.4, 0.25], [0, -1, 0, 4, 3, 2], 4)
    assert a.voxels.dtype == torch.float32 and torch.equal(a.voxels, b.voxels.float())
    assert torch.equal(a.point_voxel, b.point_voxel) and torch.equal(a.coords, b.coords)


def test_voxelize_is_the_same_for_one_and_two_threads():
    pts = lidar_scan(n_beams=32, n_azimuth=1000)
    prev = torch.get_num_threads()
    try:
        outs = []
        for t in (1, 2):
            torch.set_num_threads(t)
            outs.append(voxelize(pts, [0.05, 0.05, 0.1], [0, -40, -3, 70.4, 40, 1], 5, 8000, empty_mean=True))
    finally:
        torch.set_num_threads(prev)
    for a, b in zip(*outs):
        assert torch.equal(a, b)


def test_voxelize_feeds_a_sparse_tensor():
    """coords in xyz order plus a batch column are a SparseTensor's sites (unique, in the grid)."""
    pts = small_cloud(1000, 3, 4, seed=11)
    vsize, prange = [0.25, 0.25, 0.25], [0.0, 0.0, 0.0, 4.0, 4.0, 2.0]
    v = voxelize(pts, vsize, prange, 8)
    coords = torch.cat([torch.zeros(len(v.coords), 1, dtype=torch.int32), v.coords], 1)
    x = sp.SparseTensor(v.voxels.sum(1) / v.num_points[:, None], coords, grid_shape(vsize, prange), 1)
    y = sp.SubMConv3d(4, 2, 3)(x)
    assert y.features.shape == (len(v.coords), 2) and torch.unique(coords, dim=0).shape[0] == len(coords)


def test_grid_shape_rounds_in_float32_halves_away_from_zero():
    assert grid_shape([0.05, 0.05, 0.1], [0, -40, -3, 70.4, 40, 1]) == [1408, 1600, 40]
    assert grid_shape([0.16, 0.16, 4], [0, -39.68, -3, 69.12, 39.68, 1]) == [432, 496, 1]
    assert grid_shape([1.0], [0.0, 2.5]) == [3]  # 2.5 -> 3, not numpy's 2
    assert math.isclose(sum(grid_shape([0.1, 0.1], [0, 0, 1, 1])), 20)


def test_voxelize_errors_name_the_argument():
    pts = torch.zeros(4, 4)
    with pytest.raises(ValueError, match="float32 or float64"):
        voxelize(pts.half(), [1, 1, 1], [0, 0, 0, 1, 1, 1], 2)
    with pytest.raises(ValueError, match=r"\[N, C\] tensor"):
        voxelize(torch.zeros(4), [1, 1, 1], [0, 0, 0, 1, 1, 1], 2)
    with pytest.raises(ValueError, match="fewer columns"):
        voxelize(torch.zeros(4, 2), [1, 1, 1], [0, 0, 0, 1, 1, 1], 2)
    with pytest.raises(ValueError, match="voxel_size\\[1\\] must be > 0"):
        voxelize(pts, [1, 0, 1], [0, 0, 0, 1, 1, 1], 2)
    with pytest.raises(ValueError, match="holds no voxel"):
        voxelize(pts, [1, 1, 1], [0, 0, 0, 1, 0, 1], 2)
    with pytest.raises(ValueError, match="twice as many"):
        voxelize(pts, [1, 1, 1], [0, 0, 1, 1], 2)
    with pytest.raises(ValueError, match="max_points_per_voxel must be >= 1"):
        voxelize(pts, [1, 1, 1], [0, 0, 0, 1, 1, 1], 0)
    with pytest.raises(ValueError, match="axes_order"):
        voxelize(pts, [1, 1, 1], [0, 0, 0, 1, 1, 1], 2, axes_order="yxz")
    with pytest.raises(RuntimeError, match="point_axes\\[0\\] = 7 is not a column"):
        torch.ops.sgn.voxelize(pts, [1.0], [0.0], [2], [7], 5, 2)
    with pytest.raises(RuntimeError, match="one entry per axis"):
        torch.ops.sgn.voxelize(pts, [1.0, 1.0], [0.0], [2], [0], 5, 2)
