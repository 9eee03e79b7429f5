"""SemanticKITTI (SPEC §12.1): ``<root>/dataset/...``.

| what | path |
|---|---|
| images | ``dataset/sequences/XX/image_2/NNNNNN.png`` |
| calib, poses | ``dataset/sequences/XX/calib.txt``, ``poses.txt`` |
| voxels | ``dataset/sequences/XX/voxels/NNNNNN.{bin,label,invalid,occluded}`` |
| labels | ``dataset/<labels_dir = labels>/XX/NNNNNN_1_1.npy``, ``_1_2.npy`` |
| depth | ``dataset/<depth_dir = sequences_msnet3d_depth>/sequences/XX/NNNNNN.npy`` |
| pseudo-lidar | ``dataset/<lidar_dir = sequences_msnet3d_lidar>/sequences/XX/NNNNNN.bin`` |

The keyframes of a sequence are its ``voxels/*.bin`` files, sorted.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sgn.data import io
from sgn.data.dataset import SSCDataset
from sgn.data.projection import lidar_poses_from_camera
from sgn.data.registry import register_dataset

SEMANTIC_KITTI_SPLITS: dict[str, tuple[str, ...]] = {
    "train": ("00", "01", "02", "03", "04", "05", "06", "07", "09", "10"),
    "val": ("08",),
    "test": tuple(f"{i:02d}" for i in range(11, 22)),
}


def normalize_sequence(seq: str | int) -> str:
    s = str(seq)
    return s.zfill(2) if s.isdigit() else s


def semantic_kitti_base(root: str | Path) -> Path:
    """``<root>/dataset``; a root that is that folder itself (holds ``sequences/``) is accepted too."""
    root = Path(root)
    if not (root / "dataset").is_dir() and (root / "sequences").is_dir():
        return root
    return root / "dataset"


@register_dataset("semantickitti")  # and its aliases: synthetic, semantic_kitti
class SemanticKITTIDataset(SSCDataset):
    """SemanticKITTI SSC samples; see :class:`sgn.data.dataset.SSCDataset` for the arguments."""

    dataset_name = "semantickitti"
    splits = SEMANTIC_KITTI_SPLITS
    splits_without_labels = ("test",)
    default_depth_dir = "sequences_msnet3d_depth"
    default_lidar_dir = "sequences_msnet3d_lidar"
    default_labels_dir = "labels"

    def __init__(self, root: str | Path, split: str = "train", **kwargs: Any) -> None:
        if kwargs.get("sequences") is not None:
            kwargs["sequences"] = [normalize_sequence(s) for s in kwargs["sequences"]]
        self._base = semantic_kitti_base(root)
        super().__init__(root, split, **kwargs)

    @property
    def base(self) -> Path:
        return self._base

    def _seq_dir(self, seq: str) -> Path:
        return self.base / "sequences" / seq

    def _load_sequence_info(self, seq: str) -> dict[str, Any]:
        calib = io.read_calib(self._seq_dir(seq) / "calib.txt")
        Tr = calib["Tr"]
        cam_poses = io.read_poses(self._seq_dir(seq) / "poses.txt")
        lidar = lidar_poses_from_camera(cam_poses, Tr)
        return {
            "P2": calib["P2"],
            "K": calib["P2"][:3, :3].copy(),
            "Tr": Tr,
            "poses": {i: lidar[i] for i in range(len(lidar))},
            "num_frames": len(lidar),
        }

    def _image_path(self, seq: str, frame: int) -> Path:
        return self._seq_dir(seq) / "image_2" / f"{frame:06d}.png"

    def _points_path(self, seq: str, frame: int) -> Path:
        return self.base / self.lidar_dir / "sequences" / seq / f"{frame:06d}.bin"

    def depth_path(self, seq: str, frame: int) -> Path:
        return self.base / self.depth_dir / "sequences" / seq / f"{frame:06d}.npy"

    def _label_npy_path(self, seq: str, frame_id: str, scale: str) -> Path:
        return self.base / self.labels_dir / seq / f"{frame_id}_{scale}.npy"

    def _voxel_path(self, seq: str, frame_id: str, ext: str) -> Path:
        return self._seq_dir(seq) / "voxels" / f"{frame_id}.{ext}"
