"""Depth -> pseudo-lidar (SPEC §6.1): exact inverse of the projection, and recovery of the synthetic scene."""

from __future__ import annotations

import numpy as np
import pytest

from sgn.data import io
from sgn.data.depth import bf_from_calib, depth_to_points, disparity_to_depth, semantic_kitti_bf, sgbm_depth
from sgn.data.projection import project_points


def _calib():
    P2 = np.array([[700.0, 0, 600, 700 * 0.06], [0, 700.0, 180, 0], [0, 0, 1, 0]])
    Tr = np.eye(4)
    Tr[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]
    Tr[:3, 3] = (0.01, -0.08, -0.27)
    return P2, Tr


def test_back_projection_inverts_the_full_p2_projection():
    P2, Tr = _calib()
    rng = np.random.default_rng(0)
    depth = rng.uniform(2, 60, (37, 41)).astype(np.float32)
    pts = depth_to_points(depth, P2, Tr)
    assert pts.shape == (37 * 41, 4) and pts.dtype == np.float32 and np.all(pts[:, 3] == 1)
    uv, mask = project_points(pts[:, :3], Tr, P2, (37, 41))
    v, u = np.meshgrid(np.arange(37), np.arange(41), indexing="ij")
    assert mask.all()
    np.testing.assert_array_equal(uv, np.stack([u.ravel(), v.ravel()], 1))
    # the point of pixel (u0, v0) = principal point is straight ahead of camera 2 at depth d
    P2c = P2.copy()
    P2c[0, 2], P2c[1, 2] = 3, 2
    one = depth_to_points(np.full((5, 7), 10.0, np.float32), P2c, Tr)
    x_cam0 = np.array([-0.06, 0.0, 10.0])  # camera 2 sits 6 cm left (−x) of camera 0
    expected = Tr[:3, :3].T @ (x_cam0 - Tr[:3, 3])
    np.testing.assert_allclose(one[2 * 7 + 3, :3], expected, atol=1e-5)


def test_points_behind_or_too_high_are_dropped():
    P2, Tr = _calib()
    depth = np.full((4, 4), 100.0, np.float32)
    depth[0, 0] = -5.0  # behind the lidar after the transform
    pts = depth_to_points(depth, P2, Tr, max_z=80.0)
    assert len(pts) == 15 and np.all(pts[:, 0] >= 0)
    assert len(depth_to_points(depth, P2, Tr, max_z=-100.0)) == 0


def test_disparity_and_baselines():
    np.testing.assert_allclose(disparity_to_depth(np.array([2.0, 0.0]), 388.1823), [194.09115, 388.1823e8], rtol=1e-6)
    assert semantic_kitti_bf("03") == 389.6304 and semantic_kitti_bf(8) == 381.8293 and semantic_kitti_bf(0) == 388.1823
    P2, _ = _calib()
    P3 = P2.copy()
    P3[0, 3] = -700 * 0.48
    assert bf_from_calib(P2, P3) == pytest.approx(700 * 0.54)


def _visible_voxels(occ, P2, Tr, image_hw, origin, s):
    """Oracle: march every pixel ray of camera 2 through the label grid to its first occupied voxel."""
    H, W = image_hw
    K = P2[:, :3]
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    dc = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], -1).reshape(-1, 3)
    R = Tr[:3, :3].T
    centre = R @ (np.array([-P2[0, 3] / K[0, 0], 0, 0]) - Tr[:3, 3])
    d = dc @ R.T
    gs = np.array(occ.shape)
    vis = np.zeros(occ.shape, bool)
    t = np.full(len(d), 0.1)
    act = np.arange(len(d))
    while len(act):
        idx = np.floor((centre + d[act] * t[act, None] - origin) / s).astype(int)
        inb = np.all((idx >= 0) & (idx < gs), 1)
        cl = np.clip(idx, 0, gs - 1)
        hit = inb & occ[cl[:, 0], cl[:, 1], cl[:, 2]]
        vis[tuple(cl[hit].T)] = True
        t[act] += s / 4
        act = act[~hit & (t[act] < 80)]
    return vis


def _dilate(m):
    out = m.copy()
    for ax in range(3):
        for sh in (-1, 1):
            out |= np.roll(m, sh, axis=ax)
    return out


def test_pseudo_lidar_recovers_the_visible_surface(synthetic_small):
    root, cfg = synthetic_small
    seq = root / "dataset" / "sequences" / "00"
    grid, s, origin = tuple(cfg["grid_size"]), cfg["voxel_size"], np.array(cfg["origin"])
    calib = io.read_calib(seq / "calib.txt")
    occ = io.read_voxel_label(seq / "voxels" / "000005.label", grid) > 0
    depth = io.read_depth(root / "dataset" / "sequences_msnet3d_depth" / "sequences" / "00" / "000005.npy")
    vis = _visible_voxels(occ, calib["P2"], calib["Tr"], depth.shape, origin, s)
    pts = io.read_points(root / "dataset" / "sequences_msnet3d_lidar" / "sequences" / "00" / "000005.bin")[:, :3]
    np.testing.assert_allclose(pts, depth_to_points(depth, calib["P2"], calib["Tr"])[:, :3])

    def scores(p):
        idx = np.floor((p - origin) / s).astype(int)
        idx = idx[np.all((idx >= 0) & (idx < grid), 1)]
        hit = np.zeros(grid, bool)
        hit[tuple(idx.T)] = True
        recall = (vis & hit).sum() / vis.sum()
        recall1 = (vis & _dilate(hit)).sum() / vis.sum()
        precision1 = _dilate(occ)[tuple(idx.T)].mean()
        return recall, recall1, precision1

    recall, recall1, precision1 = scores(pts)
    assert vis.sum() > 500
    print(f"pseudo-lidar: exact hit {recall:.3f}, within 1 voxel {recall1:.3f}, precision within 1 voxel {precision1:.3f}")
    assert recall > 0.6 and recall1 > 0.85 and precision1 > 0.9, (recall, recall1, precision1)
    # a 1 m calibration error is clearly visible in the same scores
    shifted = scores(pts + np.array([0.0, 1.0, 0.0]))
    assert shifted[0] < recall - 0.2 and shifted[2] < precision1 - 0.1, shifted


def test_sgbm_depth_on_the_synthetic_stereo_pair(synthetic_small):
    root, _ = synthetic_small
    seq = root / "dataset" / "sequences" / "00"
    calib = io.read_calib(seq / "calib.txt")
    left, right = io.read_image(seq / "image_2" / "000005.png"), io.read_image(seq / "image_3" / "000005.png")
    truth = io.read_depth(root / "dataset" / "sequences_msnet3d_depth" / "sequences" / "00" / "000005.npy")
    est = sgbm_depth(left, right, bf_from_calib(calib["P2"], calib["P3"]), max_disparity=96)
    assert est.shape == truth.shape and np.isfinite(est).all()
    near = truth < 30
    rel = np.abs(est[near] - truth[near]) / truth[near]
    print(f"sgbm: median relative depth error {np.median(rel):.3f} (depth < 30 m)")
    assert np.median(rel) < 0.15
