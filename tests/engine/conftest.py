"""Fixtures of the engine tests: a tiny synthetic dataset and sgn_tiny configs for it."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import torch
import yaml

# The test machines are small and shared: one intra-op thread per process is several
# times faster than oversubscribed OpenMP threads, and results do not depend on it.
torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[2]
TINY_CONFIG = REPO / "configs" / "sgn_tiny.yaml"


@pytest.fixture(scope="session")
def synthetic_root(tmp_path_factory) -> Path:
    """Synthetic SemanticKITTI layout, ``tiny`` preset (64x64x8 grid, 64x192 images):
    train sequence 00 and val sequence 08 with 2 keyframes each (frames 0 and 5)."""
    from sgn.data import make_synthetic_dataset

    root = tmp_path_factory.mktemp("synthetic")
    make_synthetic_dataset(root, sequences=("00", "08"), frames=10, seed=0, preset="tiny")
    return root


def tiny_config(root: Path, **train) -> dict:
    """sgn_tiny on the tiny synthetic data; ``train`` overrides the train section."""
    from sgn.data import synthetic_data_config

    with open(TINY_CONFIG) as f:
        cfg = yaml.safe_load(f)
    cfg["data"] = synthetic_data_config(root, "tiny", frames=cfg["data"]["frames"])
    cfg["train"].update({"batch_size": 1, "num_workers": 0, "val_every": 0, "warmup_iters": 2})
    cfg["train"].update(train)
    return copy.deepcopy(cfg)


def write_config(cfg: dict, path: Path) -> Path:
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path
