"""SSCBench-KITTI-360 (SPEC §12.2): ``<root>/...``.

| what | path |
|---|---|
| images | ``data_2d_raw/<seq>/image_00/data_rect/NNNNNN.png`` (10-digit names accepted) |
| voxels | ``data_2d_raw/<seq>/voxels/NNNNNN.{bin,label,invalid}`` (labels in the 19-class space) |
| poses | ``data_2d_raw/<seq>/poses.txt``: ``frame_index`` + 3x4 IMU -> world |
| labels | ``<labels_dir = preprocess/labels>/<seq>/NNNNNN_1_1.npy``, ``_1_2.npy`` |
| depth | ``<depth_dir = msnet3d_depth>/sequences/<seq>/NNNNNN.npy`` |
| pseudo-lidar | ``<lidar_dir = msnet3d_pseudo_lidar>/<seq>/NNNNNN.bin`` |

Calibration is fixed (no calib file): K, camera -> velodyne and camera -> IMU of SPEC §12.2.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sgn.data import io
from sgn.data.dataset import SSCDataset
from sgn.data.registry import register_dataset

KITTI360_K = np.array(
    [[552.554261, 0.0, 682.049453], [0.0, 552.554261, 238.769549], [0.0, 0.0, 1.0]], dtype=np.float64
)
KITTI360_CAM_TO_VELO = io.to_homogeneous(np.array([
    0.04307104361, -0.08829286498, 0.995162929, 0.8043914418,
    -0.999004371, 0.007784614041, 0.04392796942, 0.2993489574,
    -0.01162548558, -0.9960641394, -0.08786966659, -0.1770225824,
]))
KITTI360_CAM_TO_POSE = io.to_homogeneous(np.array([
    0.0371783278, -0.0986182135, 0.9944306009, 1.5752681039,
    0.9992675562, -0.0053553387, -0.0378902567, 0.0043914093,
    0.0090621821, 0.9951109327, 0.0983468786, -0.65,
]))


def rigid_inverse(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


KITTI360_TR = rigid_inverse(KITTI360_CAM_TO_VELO)  # velodyne -> camera 0

def _seq(i: int) -> str:
    return f"2013_05_28_drive_{i:04d}_sync"


KITTI360_SPLITS: dict[str, tuple[str, ...]] = {
    "train": tuple(_seq(i) for i in (0, 2, 3, 4, 5, 7, 10)),
    "val": (_seq(6),),
    "test": (_seq(9),),
}


@register_dataset("kitti360")
class KITTI360Dataset(SSCDataset):
    """SSCBench-KITTI-360 SSC samples (labels exist for all three splits)."""

    dataset_name = "kitti360"
    splits = KITTI360_SPLITS
    splits_without_labels = ()
    default_depth_dir = "msnet3d_depth"
    default_lidar_dir = "msnet3d_pseudo_lidar"
    default_labels_dir = "preprocess/labels"

    def __init__(self, root: str | Path, split: str = "train", **kwargs: Any) -> None:
        kwargs.setdefault("image_size", (376, 1408))
        super().__init__(root, split, **kwargs)

    def _seq_dir(self, seq: str) -> Path:
        return self.root / "data_2d_raw" / seq

    def _has_pose_rule(self) -> bool:
        return True

    def _load_sequence_info(self, seq: str) -> dict[str, Any]:
        imu = io.read_poses_kitti360(self._seq_dir(seq) / "poses.txt")
        lidar = {k: P @ KITTI360_CAM_TO_POSE @ KITTI360_TR for k, P in imu.items()}
        img_dir = self._seq_dir(seq) / "image_00" / "data_rect"
        n_img = len(list(img_dir.glob("*.png"))) if img_dir.is_dir() else 0
        P2 = np.zeros((3, 4))
        P2[:, :3] = KITTI360_K
        return {"P2": P2, "K": KITTI360_K.copy(), "Tr": KITTI360_TR, "poses": lidar,
                "num_frames": max(n_img, max(lidar, default=-1) + 1)}

    def _image_path(self, seq: str, frame: int) -> Path:
        d = self._seq_dir(seq) / "image_00" / "data_rect"
        p = d / f"{frame:06d}.png"
        return p if p.is_file() else d / f"{frame:010d}.png"

    def _points_path(self, seq: str, frame: int) -> Path:
        return self.root / self.lidar_dir / seq / f"{frame:06d}.bin"

    def depth_path(self, seq: str, frame: int) -> Path:
        return self.root / self.depth_dir / "sequences" / seq / f"{frame:06d}.npy"

    def _label_npy_path(self, seq: str, frame_id: str, scale: str) -> Path:
        return self.root / self.labels_dir / seq / f"{frame_id}_{scale}.npy"

    def _voxel_path(self, seq: str, frame_id: str, ext: str) -> Path:
        return self._seq_dir(seq) / "voxels" / f"{frame_id}.{ext}"
