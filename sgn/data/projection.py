"""Voxel centroids -> image pixels and FOV masks (SPEC §4.1), poses and temporal frames (§4.3).

Everything is vectorized numpy, computed once per sample in the data loader.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np


def affine(points: np.ndarray, M: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
    """``points @ M.T + t`` for ``points [..., 3]``, ``M [k, 3]`` -> ``[..., k]`` float64.

    Written out per output column: numpy's BLAS matmul with an inner size of 3 runs
    multi-threaded and stalls badly when the CPUs are shared (data-loader workers).
    """
    p = np.asarray(points, dtype=np.float64)
    M = np.asarray(M, dtype=np.float64)
    out = np.empty(p.shape[:-1] + (M.shape[0],), dtype=np.float64)
    for k in range(M.shape[0]):
        col = p[..., 0] * M[k, 0] + p[..., 1] * M[k, 1] + p[..., 2] * M[k, 2]
        out[..., k] = col if t is None else col + t[k]
    return out


def voxel_centroids(grid_size: Sequence[int], voxel_size: float, origin: Sequence[float]) -> np.ndarray:
    """Centroids of every voxel, C-order (x, y, z) -> ``[X*Y*Z, 3]`` float32.

    Computed in float32 as ``origin + s·(idx + 0.5)`` like the reference (SPEC §4.1).
    """
    X, Y, Z = (int(g) for g in grid_size)
    ix, iy, iz = np.meshgrid(np.arange(X), np.arange(Y), np.arange(Z), indexing="ij")
    idx = np.stack([ix, iy, iz], -1).reshape(-1, 3).astype(np.float32)
    s = np.float32(voxel_size)
    return (np.asarray(origin, dtype=np.float32) + s * (idx + np.float32(0.5))).astype(np.float32)


def project_points(
    points: np.ndarray,
    extrinsic: np.ndarray,
    projection: np.ndarray,
    image_size: Sequence[int],
) -> tuple[np.ndarray, np.ndarray]:
    """Project lidar-frame points to rounded pixels.

    Args:
        points: ``[N, 3]`` points (float32 centroids for reference parity).
        extrinsic: ``[4, 4]`` lidar -> camera transform ``E_t``.
        projection: ``[3, 3]`` intrinsics K (reference convention: P2's 4th column
            ignored) or the full ``[3, 4]`` P2 (``q`` is then taken homogeneous).
        image_size: crop ``(H, W)``.

    Returns:
        ``uv [N, 2]`` int64 (u = column, v = row, rounded half-to-even) and
        ``mask [N]`` bool = inside the crop and in front of the camera.
    """
    pts = np.asarray(points)
    E = np.asarray(extrinsic, dtype=np.float64)
    q = affine(pts, E[:3, :3], E[:3, 3])  # [N, 3], float64
    P = np.asarray(projection)
    if P.shape == (3, 3):
        img = affine(q, P.astype(np.float32).astype(np.float64))
    elif P.shape == (3, 4):
        P64 = P.astype(np.float64)
        img = affine(q, P64[:, :3], P64[:, 3])
    else:
        raise ValueError(f"projection must be [3, 3] or [3, 4], got {P.shape}")
    z = img[:, 2:3]
    uv = np.round(img[:, :2] / np.maximum(z, 1e-6)).astype(np.int64)
    H, W = int(image_size[0]), int(image_size[1])
    mask = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H) & (q[:, 2] > 0)
    return uv, mask


def lidar_poses_from_camera(cam_poses: np.ndarray, Tr: np.ndarray) -> np.ndarray:
    """SemanticKITTI: camera-0 poses ``[N, 4, 4]`` -> lidar poses ``inv(Tr)·P·Tr`` (SPEC §12.1)."""
    Tr = np.asarray(Tr, dtype=np.float64)
    return np.linalg.inv(Tr) @ np.asarray(cam_poses, dtype=np.float64) @ Tr


def camera_poses_from_lidar(lidar_poses: np.ndarray, Tr: np.ndarray) -> np.ndarray:
    """Inverse of :func:`lidar_poses_from_camera`: ``Tr·Pose·inv(Tr)``."""
    Tr = np.asarray(Tr, dtype=np.float64)
    return Tr @ np.asarray(lidar_poses, dtype=np.float64) @ np.linalg.inv(Tr)


def temporal_extrinsic(Tr: np.ndarray, pose_current: np.ndarray, pose_past: np.ndarray) -> np.ndarray:
    """``E_t = Tr · inv(Pose(f')) · Pose(f)``: current lidar frame -> camera of frame f'."""
    return np.asarray(Tr, np.float64) @ np.linalg.inv(np.asarray(pose_past, np.float64)) @ np.asarray(pose_current, np.float64)


def relative_pose(pose_current: np.ndarray, pose_past: np.ndarray) -> np.ndarray:
    """``inv(Pose(f)) · Pose(f')``: lidar frame f' -> current lidar frame f (SPEC §6.2)."""
    return np.linalg.inv(np.asarray(pose_current, np.float64)) @ np.asarray(pose_past, np.float64)


def resolve_frames(
    frame: int,
    offsets: Sequence[int],
    num_frames: int,
    available: set[int] | None = None,
) -> list[int]:
    """Frame index for every temporal offset, with the SPEC §4.3 boundary rule.

    ``frame + offset`` outside ``[0, num_frames - 1]`` (or, with ``available``, a frame
    without a pose) falls back to the current ``frame``.
    """
    out = []
    for off in offsets:
        g = int(frame) + int(off)
        ok = 0 <= g < num_frames and (available is None or (g in available and frame in available))
        out.append(g if ok else int(frame))
    return out
