"""Voxel -> pixel projection, FOV masks and temporal extrinsics against hand-computed values (SPEC §4)."""

from __future__ import annotations

import numpy as np

from sgn.data.projection import (
    camera_poses_from_lidar,
    lidar_poses_from_camera,
    project_points,
    relative_pose,
    resolve_frames,
    temporal_extrinsic,
    voxel_centroids,
)

# velodyne (x fwd, y left, z up) -> camera (x right, y down, z fwd)
AXES = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], dtype=np.float64)
K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])


def _translation(x, y=0.0, z=0.0):
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def test_voxel_centroids_are_c_order_from_the_lower_corner():
    c = voxel_centroids((2, 3, 4), 0.4, (0.0, -25.6, -2.0))
    assert c.shape == (24, 3) and c.dtype == np.float32
    np.testing.assert_allclose(c[0], (0.2, -25.4, -1.8), atol=1e-6)
    np.testing.assert_allclose(c[1], (0.2, -25.4, -1.4), atol=1e-6)  # z is the fastest axis
    np.testing.assert_allclose(c[4], (0.2, -25.0, -1.8), atol=1e-6)
    np.testing.assert_allclose(c[12], (0.6, -25.4, -1.8), atol=1e-6)


def test_known_point_lands_on_hand_computed_pixel():
    Tr = _translation(0.0, -0.1, 0.0) @ AXES  # camera 10 cm above the lidar... in camera y (down) -> -0.1
    pts = np.array([[10.0, 1.0, 0.5], [20.0, -2.0, -1.0], [-5.0, 0.0, 0.0], [10.0, -10.0, 0.0]], dtype=np.float32)
    uv, mask = project_points(pts, Tr, K, (80, 100))
    # p = (10, 1, 0.5): cam = (-1, -0.5 - 0.1, 10) -> u = 100·(-1)/10 + 50 = 40, v = 100·(-0.6)/10 + 40 = 34
    assert uv[0].tolist() == [40, 34]
    # p = (20, -2, -1): cam = (2, 0.9, 20) -> u = 60, v = 44.5 -> 44 (half to even)
    assert uv[1].tolist() == [60, 44]
    assert mask.tolist() == [True, True, False, False]  # behind the camera; u = 150 outside the 100-wide crop
    assert uv[3, 0] == 150


def test_full_p2_adds_the_camera_offset():
    P2 = np.concatenate([K, np.array([[100.0 * 0.06], [0], [0]])], 1)  # camera 6 cm left of camera 0
    pts = np.array([[10.0, 1.0, 0.5]], dtype=np.float32)
    uv_k, _ = project_points(pts, AXES, K, (80, 100))
    uv_p, _ = project_points(pts, AXES, P2, (80, 100))
    # (100·(-1) + 6) / 10 + 50 = 40.6 -> 41 instead of 40
    assert uv_k[0].tolist() == [40, 35] and uv_p[0].tolist() == [41, 35]


def test_rounding_is_half_to_even_like_the_reference():
    # u = 100·x_c/z + 50 with z = 10: x_c = -0.25 -> 47.5 -> 48; x_c = -0.75 -> 42.5 -> 42
    pts = np.array([[10.0, 0.25, 0.0], [10.0, 0.75, 0.0]], dtype=np.float32)
    uv, _ = project_points(pts, AXES, K, (80, 100))
    assert uv[:, 0].tolist() == [48, 42]


def test_temporal_extrinsic_from_known_poses():
    # frame f' is 3 m behind frame f along x: a point 10 m ahead of f is 13 m ahead of f'
    pose_f, pose_past = _translation(5.0), _translation(2.0)
    E = temporal_extrinsic(AXES, pose_f, pose_past)
    uv, mask = project_points(np.array([[10.0, 1.0, 0.0]], dtype=np.float32), E, K, (80, 100))
    assert uv[0].tolist() == [int(np.round(50 - 100 / 13)), 40] and mask[0]
    # the past frame's points map into the current frame with inv(Pose(f))·Pose(f')
    rel = relative_pose(pose_f, pose_past)
    np.testing.assert_allclose(rel @ np.array([13.0, 1, 0, 1]), [10.0, 1, 0, 1])
    # with a rotation: lidar pose = inv(Tr)·P_cam·Tr and back
    yaw = np.deg2rad(10)
    P = np.eye(4)
    P[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    P[:3, 3] = (1.0, 2.0, 0.0)
    Tr = _translation(0.01, -0.08, -0.27) @ AXES
    cam = camera_poses_from_lidar(P[None], Tr)
    np.testing.assert_allclose(lidar_poses_from_camera(cam, Tr)[0], P, atol=1e-12)


def test_frame_boundary_rule():
    assert resolve_frames(15, [0, -12, -9, -6, -3], 20) == [15, 3, 6, 9, 12]
    assert resolve_frames(5, [0, -12, -9, -6, -3], 20) == [5, 5, 5, 5, 2]
    assert resolve_frames(2, [0, 3], 4) == [2, 2]  # past the end of the sequence
    # KITTI-360: a frame without a pose falls back too
    assert resolve_frames(15, [0, -12, -3], 20, available={3, 15}) == [15, 3, 15]
    assert resolve_frames(15, [0, -12], 20, available={3}) == [15, 15]
