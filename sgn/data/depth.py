"""Depth maps -> pseudo-lidar point clouds (SPEC §6.1), and stereo depth with OpenCV StereoSGBM.

The converter takes a depth map from any estimator (MobileStereoNet ``.npy``, SGBM,
or a synthetic render); :func:`sgbm_depth` is the estimator for users without a
learned stereo network.
"""

from __future__ import annotations

import numpy as np

from sgn.data.projection import affine

# baseline x focal (m·px) per SemanticKITTI sequence (SPEC §6.1 step 2)
KITTI360_BF = 331.5325566


def semantic_kitti_bf(sequence: str | int) -> float:
    """``bf`` of the MSNet3D depth files for a SemanticKITTI sequence."""
    s = int(sequence)
    if s == 3:
        return 389.6304
    if 4 <= s <= 12:
        return 381.8293
    return 388.1823


def bf_from_calib(P2: np.ndarray, P3: np.ndarray) -> float:
    """Baseline x focal from the rectified projection matrices: ``P2[0,3] - P3[0,3]``."""
    return float(np.asarray(P2)[0, 3] - np.asarray(P3)[0, 3])


def disparity_to_depth(disp: np.ndarray, bf: float) -> np.ndarray:
    """``d = bf / max(disp, 1e-8)`` -> float32 ``[H, W]``."""
    return (bf / np.maximum(np.asarray(disp, dtype=np.float64), 1e-8)).astype(np.float32)


def depth_to_points(
    depth: np.ndarray,
    P2: np.ndarray,
    Tr: np.ndarray,
    max_z: float = 80.0,
) -> np.ndarray:
    """Back-project every pixel of a camera-2 depth map to the lidar frame (SPEC §6.1 steps 3-4).

    Args:
        depth: ``[H, W]`` metres.
        P2: ``[3, 4]`` rectified projection of the camera (its 4th column is the
            offset from camera 0; zeros on KITTI-360).
        Tr: ``[4, 4]`` lidar -> camera-0 (rigid).
        max_z: keep points with ``p_z < max_z`` (and ``p_x >= 0``).

    Returns:
        ``[N, 4]`` float32 (x, y, z, 1.0), pixels in row-major order.
    """
    d = np.asarray(depth, dtype=np.float64)
    H, W = d.shape
    P2 = np.asarray(P2, dtype=np.float64)
    fu, fv, cu, cv = P2[0, 0], P2[1, 1], P2[0, 2], P2[1, 2]
    bx, by = -P2[0, 3] / fu, -P2[1, 3] / fv
    v, u = np.meshgrid(np.arange(H, dtype=np.float64), np.arange(W, dtype=np.float64), indexing="ij")
    xc = (u - cu) * d / fu + bx
    yc = (v - cv) * d / fv + by
    cam = np.stack([xc.ravel(), yc.ravel(), d.ravel()], 1)
    Tr = np.asarray(Tr, dtype=np.float64)
    R, t = Tr[:3, :3], Tr[:3, 3]
    p = affine(cam - t, R.T)  # R^T (x - t) for every row
    keep = (p[:, 0] >= 0) & (p[:, 2] < max_z)
    p = p[keep]
    out = np.ones((len(p), 4), dtype=np.float32)
    out[:, :3] = p
    return out


def sgbm_disparity(left: np.ndarray, right: np.ndarray, max_disparity: int = 192, block_size: int = 5) -> np.ndarray:
    """Disparity of the left image from a rectified RGB pair with OpenCV StereoSGBM -> float32 ``[H, W]``.

    Invalid pixels (no match) are filled from the nearest valid pixel to their left
    (then right) along the row, so every pixel gets a finite depth.
    """
    import cv2

    num = max(16, int(np.ceil(max_disparity / 16)) * 16)
    num = max(16, min(num, (left.shape[1] // 2) // 16 * 16))  # SGBM needs disparities < width
    matcher = cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=num,
        blockSize=block_size,
        P1=8 * 3 * block_size**2,
        P2=32 * 3 * block_size**2,
        disp12MaxDiff=1,
        uniquenessRatio=10,
        speckleWindowSize=100,
        speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    gl = cv2.cvtColor(np.ascontiguousarray(left), cv2.COLOR_RGB2GRAY)
    gr = cv2.cvtColor(np.ascontiguousarray(right), cv2.COLOR_RGB2GRAY)
    disp = matcher.compute(gl, gr).astype(np.float32) / 16.0
    return _fill_invalid_rows(disp)


def _fill_invalid_rows(disp: np.ndarray) -> np.ndarray:
    valid = disp > 0
    H, W = disp.shape
    cols = np.where(valid, np.arange(W)[None, :], -1)
    last = np.maximum.accumulate(cols, axis=1)  # nearest valid to the left
    cols_r = np.where(valid, np.arange(W)[None, :], W)
    nxt = np.minimum.accumulate(cols_r[:, ::-1], axis=1)[:, ::-1]  # nearest valid to the right
    src = np.where(last >= 0, last, nxt)
    rows = np.arange(H)[:, None].repeat(W, 1)
    has = src < W
    out = np.full_like(disp, 0.0)
    out[has] = disp[rows[has], src[has]]
    out[out <= 0] = 1e-3  # rows without any match: far away
    return out


def sgbm_depth(left: np.ndarray, right: np.ndarray, bf: float, max_disparity: int = 192) -> np.ndarray:
    """Stereo depth (metres) of the left image -> float32 ``[H, W]``."""
    return disparity_to_depth(sgbm_disparity(left, right, max_disparity), bf)
