"""Fixtures of the engine tests: a tiny synthetic dataset (configs for it: tests.helpers)."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def synthetic_root(tmp_path_factory) -> Path:
    """Synthetic SemanticKITTI layout, ``tiny`` preset (64x64x8 grid, 64x192 images):
    train sequence 00 and val sequence 08 with 2 keyframes each (frames 0 and 5)."""
    from sgn.data import make_synthetic_dataset

    root = tmp_path_factory.mktemp("synthetic")
    make_synthetic_dataset(root, sequences=("00", "08"), frames=10, seed=0, preset="tiny")
    return root
