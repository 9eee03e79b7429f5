"""The dataset base class and ``collate`` (docs/INTERFACES.md "Batches"; ``build_dataset`` is in ``sgn.data.registry``).

A sample (``dataset[i]``) is a dict of tensors:

| key | shape / type |
|---|---|
| ``img`` | ``[T, 3, H, W]`` float32, normalised (SPEC §3), current frame first |
| ``proj_uv`` | ``[T, Nf, 2]`` int64, rounded (u, v) of every 1:2 voxel centroid (C-order) |
| ``fov_mask`` | ``[T, Nf]`` bool |
| ``points`` | ``[P, 3]`` float32, pseudo-lidar of the T frames in the current lidar frame |
| ``target_1_1`` | ``[X, Y, Z]`` int64, 255 = ignore (absent without labels) |
| ``target_1_2`` | ``[X/2, Y/2, Z/2]`` int64 |
| ``meta`` | dict: ``sequence``, ``frame_id``, ``dataset``, ``frames`` (resolved ids), ``flipped`` |
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from sgn.data import io
from sgn.data.classes import ClassTable, get_class_table
from sgn.data.labels import downsample_labels, labels_from_voxel_files
from sgn.data.projection import affine, project_points, relative_pose, resolve_frames, temporal_extrinsic, voxel_centroids

log = logging.getLogger(__name__)

IMAGE_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGE_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def normalize_image(rgb: np.ndarray) -> np.ndarray:
    """``[H, W, 3]`` uint8 RGB -> ``[3, H, W]`` float32: ``/255``, ImageNet mean/std (SPEC §3)."""
    x = rgb.astype(np.float32) / 255.0
    return ((x - IMAGE_MEAN) / IMAGE_STD).transpose(2, 0, 1).copy()


class SSCDataset(torch.utils.data.Dataset):
    """Common loader of both datasets; subclasses say where files are and how poses read.

    Args:
        root: dataset root (layout per subclass).
        split: ``train`` / ``val`` / ``test``.
        frames: temporal offsets, current first (SGN-T/L: ``[0, -12, -9, -6, -3]``).
        grid_size, voxel_size, origin: the 1:1 grid (feature grid = grid_size // 2).
        image_size: crop ``(H, W)`` (top-left window).
        num_classes: must match the dataset's class table.
        depth_dir, lidar_dir, labels_dir: sub-folders (defaults per dataset).
        sequences: override the split's sequence list.
        flip_prob: probability of the horizontal-flip augmentation (train split only).
        full_projection: project with the full P2 instead of the reference's K only.
        crop_points: drop points outside the volume in the loader (the model's
            voxeliser drops them too, so results are unchanged; only memory shrinks).
        with_labels: return targets (default: unless the split has no labels).
    """

    dataset_name = "base"
    splits: dict[str, tuple[str, ...]] = {}
    splits_without_labels: tuple[str, ...] = ()
    default_depth_dir = ""
    default_lidar_dir = ""
    default_labels_dir = ""

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        frames: Sequence[int] = (0,),
        grid_size: Sequence[int] = (256, 256, 32),
        voxel_size: float = 0.2,
        origin: Sequence[float] = (0.0, -25.6, -2.0),
        image_size: Sequence[int] = (370, 1220),
        num_classes: int | None = None,
        depth_dir: str | None = None,
        lidar_dir: str | None = None,
        labels_dir: str | None = None,
        sequences: Sequence[str] | None = None,
        flip_prob: float = 0.0,
        full_projection: bool = False,
        crop_points: bool = True,
        with_labels: bool | None = None,
    ) -> None:
        self.root = Path(root)
        self.split = split
        if sequences is None:
            if split not in self.splits:
                raise ValueError(f"unknown split {split!r} for {self.dataset_name}; expected one of {sorted(self.splits)}")
            sequences = self.splits[split]
        self.frames = [int(f) for f in frames]
        if not self.frames or self.frames[0] != 0:
            raise ValueError(f"data.frames must start with the current frame 0, got {list(frames)}")
        self.grid_size = tuple(int(g) for g in grid_size)
        if any(g % 2 for g in self.grid_size):
            raise ValueError(f"data.grid_size must be even on every axis, got {self.grid_size}")
        self.feature_grid = tuple(g // 2 for g in self.grid_size)
        self.voxel_size = float(voxel_size)
        self.origin = tuple(float(o) for o in origin)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.classes: ClassTable = get_class_table(self.dataset_name)
        if num_classes is not None and int(num_classes) != self.classes.num_classes:
            raise ValueError(
                f"data.num_classes = {num_classes} but {self.dataset_name} has {self.classes.num_classes} classes"
            )
        self.depth_dir = depth_dir or self.default_depth_dir
        self.lidar_dir = lidar_dir or self.default_lidar_dir
        self.labels_dir = labels_dir or self.default_labels_dir
        self.flip_prob = float(flip_prob) if split == "train" else 0.0
        self._aug_epoch, self._aug_seed = 0, 0
        self.full_projection = bool(full_projection)
        self.crop_points = bool(crop_points)
        self.with_labels = (split not in self.splits_without_labels) if with_labels is None else bool(with_labels)
        lo = np.asarray(self.origin)
        self.volume = (lo, lo + self.voxel_size * np.asarray(self.grid_size))
        self._centroids = voxel_centroids(self.feature_grid, 2 * self.voxel_size, self.origin)

        self.samples: list[tuple[str, str]] = []
        self._proj_cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._seq_info: dict[str, dict[str, Any]] = {}
        missing = []
        for seq in sequences:
            seq = str(seq)
            frame_ids = self._list_keyframes(seq)
            if frame_ids is None:
                missing.append(seq)
                continue
            info = self._load_sequence_info(seq)
            # SemanticKITTI poses cover every frame; KITTI-360 keyframes may lack one (SPEC §4.3 fallback)
            needs_pose = len(self.frames) > 1 and not self._has_pose_rule()
            bad = [f for f in frame_ids if int(f) not in info["poses"]] if needs_pose else []
            if bad:
                raise ValueError(
                    f"{self._poses_path(seq)}: no pose for keyframe(s) {', '.join(bad[:3])} of sequence {seq} "
                    f"(the file covers {len(info['poses'])} frames)"
                )
            self._seq_info[seq] = info
            self.samples.extend((seq, f) for f in frame_ids)
        if missing:
            log.warning("%s %s: sequences not found under %s: %s", self.dataset_name, split, self.root, ", ".join(missing))
        if not self.samples:
            raise FileNotFoundError(
                f"{self.root}: no {self.dataset_name} samples for split {split!r} "
                f"(looked for sequences {', '.join(map(str, sequences))})"
            )

    # ------------------------------------------------------------------ layout hooks
    def _seq_dir(self, seq: str) -> Path:
        """The folder of one sequence (holding ``voxels/``)."""
        raise NotImplementedError

    def _list_keyframes(self, seq: str) -> list[str] | None:
        """Sorted frame ids of the keyframes (the ``voxels/*.bin`` files), or None when the sequence is absent."""
        vox = self._seq_dir(seq) / "voxels"
        if not vox.is_dir():
            return None
        return sorted(p.stem for p in vox.glob("*.bin"))

    def _load_sequence_info(self, seq: str) -> dict[str, Any]:
        """``P2`` [3, 4], ``K`` [3, 3], ``Tr`` [4, 4], ``poses`` {frame: lidar pose [4, 4]}, ``num_frames``."""
        raise NotImplementedError

    def _poses_path(self, seq: str) -> Path:
        return self._seq_dir(seq) / "poses.txt"

    def _image_path(self, seq: str, frame: int) -> Path:
        raise NotImplementedError

    def _points_path(self, seq: str, frame: int) -> Path:
        raise NotImplementedError

    def _label_npy_path(self, seq: str, frame_id: str, scale: str) -> Path:
        raise NotImplementedError

    def _voxel_path(self, seq: str, frame_id: str, ext: str) -> Path:
        raise NotImplementedError

    def _has_pose_rule(self) -> bool:
        """KITTI-360: a frame without a pose also falls back to the current frame."""
        return False

    # ------------------------------------------------------------------ augmentation
    def set_epoch(self, epoch: int, seed: int = 0) -> None:
        """Random decisions of the next samples depend on (seed, epoch, index) only.

        Data-loader workers are forked afresh for every epoch, so the value reaches them;
        a run resumed mid-epoch (other workers, other sample-to-worker assignment) makes
        the same decisions as an uninterrupted one.
        """
        self._aug_epoch = int(epoch)
        self._aug_seed = int(seed)

    def flip_decision(self, index: int) -> bool:
        """Whether sample ``index`` is flipped in the current epoch (``flip_prob`` of the time)."""
        seq = np.random.SeedSequence([self._aug_seed & 0xFFFFFFFF, self._aug_epoch, int(index), 0xF11F])
        return float(np.random.default_rng(seq).random()) < self.flip_prob

    # ------------------------------------------------------------------ loading
    def __len__(self) -> int:
        return len(self.samples)

    def load_image(self, seq: str, frame: int) -> np.ndarray:
        path = self._image_path(seq, frame)
        rgb = io.read_image(path)
        H, W = self.image_size
        if rgb.shape[0] < H or rgb.shape[1] < W:
            raise ValueError(f"{path}: image is {rgb.shape[0]}x{rgb.shape[1]}, smaller than the crop data.image_size {H}x{W}")
        return rgb[:H, :W]

    def load_points(self, seq: str, frame: int) -> np.ndarray:
        path = self._points_path(seq, frame)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: pseudo-lidar file not found (write it with `sgn depth`)")
        return io.read_points(path)

    def load_targets(self, seq: str, frame_id: str) -> tuple[np.ndarray, np.ndarray]:
        """1:1 and 1:2 labels (uint8); preprocessed ``.npy`` if present, else built from the voxel files."""
        p11 = self._label_npy_path(seq, frame_id, "1_1")
        p12 = self._label_npy_path(seq, frame_id, "1_2")
        if p11.is_file():
            y1 = self._check_classes(io.read_label_npy(p11, self.grid_size), p11)
        else:
            label = self._voxel_path(seq, frame_id, "label")
            if not label.is_file():
                raise FileNotFoundError(f"{p11}: labels not found (nor {label}); run `sgn prepare-labels`")
            y1 = self._labels_from_voxels(seq, frame_id)
        y2 = self._check_classes(io.read_label_npy(p12, self.feature_grid), p12) if p12.is_file() else downsample_labels(y1)
        return y1, y2

    def load_official_targets(self, seq: str, frame_id: str) -> np.ndarray:
        """1:1 ground truth from the files the official evaluation reads (``voxels/*.label`` +
        ``.invalid``) when they exist, else the prepared ``*_1_1.npy``."""
        if self._voxel_path(seq, frame_id, "label").is_file():
            return self._labels_from_voxels(seq, frame_id)
        return self.load_targets(seq, frame_id)[0]

    def _labels_from_voxels(self, seq: str, frame_id: str) -> np.ndarray:
        # one rule with `sgn prepare-labels`: a raw id the learning map does not know is an error
        label = self._voxel_path(seq, frame_id, "label")
        invalid = self._voxel_path(seq, frame_id, "invalid")
        return labels_from_voxel_files(label, invalid if invalid.is_file() else None, self.grid_size, self.classes,
                                       strict=True)

    def _check_classes(self, labels: np.ndarray, path: Path) -> np.ndarray:
        """Prepared labels must be class ids below num_classes or the ignore value 255."""
        K = self.classes.num_classes
        bad = (labels >= K) & (labels != 255)
        if bad.any():
            vals = np.unique(labels[bad])[:5].tolist()
            raise ValueError(f"{path}: label values {vals} are neither classes 0..{K - 1} of "
                             f"{self.dataset_name} nor the ignore value 255")
        return labels

    def sample_frames(self, seq: str, frame_id: str) -> list[int]:
        info = self._seq_info[seq]
        available = set(info["poses"]) if self._has_pose_rule() else None
        return resolve_frames(int(frame_id), self.frames, info["num_frames"], available)

    def _load_frame(
        self, seq: str, cur: int, g: int, proj: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Image ``[3, H, W]``, pixels ``[Nf, 2]``, FOV mask ``[Nf]`` and points ``[P, 3]`` of frame ``g``
        seen from the current frame ``cur``."""
        info = self._seq_info[seq]
        img = normalize_image(self.load_image(seq, g))
        pts = self.load_points(seq, g)[:, :3].astype(np.float64)
        if g == cur:  # the current frame's projection depends on the sequence only
            if seq not in self._proj_cache:
                self._proj_cache[seq] = project_points(self._centroids, info["Tr"], proj, self.image_size)
            uv, mask = self._proj_cache[seq]
        else:
            poses = info["poses"]
            uv, mask = project_points(self._centroids, temporal_extrinsic(info["Tr"], poses[cur], poses[g]), proj,
                                      self.image_size)
            rel = relative_pose(poses[cur], poses[g])
            pts = affine(pts, rel[:3, :3], rel[:3, 3])  # merged in float64, then cast (SPEC §4.1)
        pts = pts.astype(np.float32)
        if self.crop_points:
            x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
            pts = pts[(x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1]) & (z >= lo[2]) & (z <= hi[2])]
        return img, uv, mask, pts

    def __getitem__(self, index: int) -> dict[str, Any]:
        seq, frame_id = self.samples[index]
        info = self._seq_info[seq]
        cur = int(frame_id)
        frames = self.sample_frames(seq, frame_id)
        proj = info["P2"] if self.full_projection else info["K"]

        imgs, uvs, masks, clouds = [], [], [], []
        lo, hi = self.volume
        loaded: dict[int, tuple] = {}  # a frame that the boundary rule repeats is read once
        for g in frames:
            if g not in loaded:
                loaded[g] = self._load_frame(seq, cur, g, proj, lo, hi)
            img, uv, mask, pts = loaded[g]
            imgs.append(img)
            uvs.append(uv)
            masks.append(mask)
            clouds.append(pts)

        sample: dict[str, Any] = {
            "img": torch.from_numpy(np.stack(imgs)),
            "proj_uv": torch.from_numpy(np.stack(uvs)),
            "fov_mask": torch.from_numpy(np.stack(masks)),
            "points": torch.from_numpy(np.concatenate(clouds, 0)),
        }
        if self.with_labels:
            y1, y2 = self.load_targets(seq, frame_id)
            sample["target_1_1"] = torch.from_numpy(y1.astype(np.int64))
            sample["target_1_2"] = torch.from_numpy(y2.astype(np.int64))
        sample["meta"] = {
            "sequence": seq,
            "frame_id": frame_id,
            "dataset": self.dataset_name,
            "frames": [f"{g:06d}" for g in frames],
            "flipped": False,
        }
        if self.flip_prob > 0 and self.flip_decision(index):
            sample = flip_sample(sample, self.image_size, self.feature_grid, self.origin, self.voxel_size * self.grid_size[1])
        return sample


def flip_sample(
    sample: dict[str, Any],
    image_size: Sequence[int],
    feature_grid: Sequence[int],
    origin: Sequence[float],
    width_y: float,
) -> dict[str, Any]:
    """Horizontal flip, consistent across images, projections, points and labels.

    The scene is mirrored about the volume's centre plane ``y = y0 + width_y / 2``
    (label grids reversed along y, points ``y -> 2·yc - y``) and every image is
    mirrored left-right. The voxel that takes the content of voxel ``(x, y, z)`` reads
    the mirrored pixel ``(W - 1 - u, v)`` of that voxel's original pixel, so each voxel
    still sees the same image content as before the flip.
    """
    W = int(image_size[1])
    Xf, Yf, Zf = (int(g) for g in feature_grid)
    out = dict(sample)
    out["img"] = sample["img"].flip(-1)
    T = sample["proj_uv"].shape[0]
    uv = sample["proj_uv"].view(T, Xf, Yf, Zf, 2).flip(2).reshape(T, -1, 2).clone()
    uv[..., 0] = W - 1 - uv[..., 0]
    out["proj_uv"] = uv
    out["fov_mask"] = sample["fov_mask"].view(T, Xf, Yf, Zf).flip(2).reshape(T, -1)
    pts = sample["points"].clone()
    yc = float(origin[1]) + width_y / 2.0
    pts[:, 1] = 2.0 * yc - pts[:, 1]
    out["points"] = pts
    for key in ("target_1_1", "target_1_2"):
        if key in sample:
            out[key] = sample[key].flip(1)
    out["meta"] = dict(sample["meta"], flipped=True)
    return out


def worker_error_message(text: str, exc_name: str) -> str | None:
    """The original one-line message inside a DataLoader's "Caught X in DataLoader worker
    process N. Original Traceback ..." text (the last ``X: message`` line), or None."""
    for line in reversed(text.strip().splitlines()):
        head, sep, rest = line.partition(": ")
        if sep and " " not in head and head.split(".")[-1] == exc_name:
            return rest
    return None


def loader_batches(loader: Any) -> Any:
    """Iterate ``loader``; an error a worker process raised is re-raised as the same type with
    its own message (naming the file), as with ``num_workers=0``, not the loader's
    "Caught ValueError in DataLoader worker process 0" text."""
    it = iter(loader)
    while True:
        try:
            batch = next(it)
        except StopIteration:
            return
        except Exception as exc:
            text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
            msg = worker_error_message(text, type(exc).__name__) if text.startswith("Caught ") else None
            if msg is None:
                raise
            try:
                clean = type(exc)(msg)
            except Exception:
                raise exc from None
            raise clean from None
        yield batch


def collate(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """Batch samples: stack tensors, concatenate point clouds with a ``points_batch`` index."""
    if not samples:
        raise ValueError("collate: empty list of samples")
    batch: dict[str, Any] = {}
    for key in ("img", "proj_uv", "fov_mask"):
        batch[key] = torch.stack([s[key] for s in samples])
    batch["points"] = torch.cat([s["points"] for s in samples], 0)
    batch["points_batch"] = torch.cat(
        [torch.full((len(s["points"]),), i, dtype=torch.int64) for i, s in enumerate(samples)]
    )
    for key in ("target_1_1", "target_1_2"):
        if all(key in s for s in samples):
            batch[key] = torch.stack([s[key] for s in samples])
    batch["meta"] = [s["meta"] for s in samples]
    return batch
