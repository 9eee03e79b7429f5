"""Datasets, on-disk formats, projections and synthetic scenes for SGN.

Modules:
  classes        class tables of both datasets (names, learning maps, weights, colours); numpy only
  io             readers / writers of every file format of SPEC §12 (bit-packed voxels, .label,
                 calib.txt, poses.txt, images, label .npy, depth .npy, pseudo-lidar .bin)
  labels         learning map and the 1:2 downsampling rule
  projection     voxel centroids -> pixels, FOV masks, poses and temporal frames (SPEC §4)
  depth          depth -> pseudo-lidar (SPEC §6.1), OpenCV StereoSGBM depth
  dataset        SSCDataset base, flip augmentation, ``collate``
  registry       dataset names -> classes (``@register_dataset``), ``build_dataset``
  semantic_kitti, kitti360   the two layouts (each registers its class)
  synthetic      procedural driving scenes written in the SemanticKITTI layout
  commands/      ``sgn make-synthetic``, ``sgn prepare-labels``, ``sgn depth``

``sgn.data.classes`` and ``sgn.data.io`` import only numpy; the torch datasets load
lazily on first use of :func:`build_dataset` / :func:`collate` or the dataset classes.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "build_dataset": "sgn.data.registry",
    "register_dataset": "sgn.data.registry",
    "dataset_names": "sgn.data.registry",
    "collate": "sgn.data.dataset",
    "SSCDataset": "sgn.data.dataset",
    "SemanticKITTIDataset": "sgn.data.semantic_kitti",
    "KITTI360Dataset": "sgn.data.kitti360",
    "make_synthetic_dataset": "sgn.data.synthetic",
    "synthetic_data_config": "sgn.data.synthetic",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'sgn.data' has no attribute {name!r}")
