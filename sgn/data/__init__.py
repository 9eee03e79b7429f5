"""Datasets, on-disk formats, projections and synthetic scenes for SGN.

``sgn.data.classes`` and ``sgn.data.io`` import only numpy; the torch datasets load
lazily on first use of :func:`build_dataset` / :func:`collate` or the dataset classes.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "build_dataset": "sgn.data.dataset",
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
