"""Shared synthetic datasets for the data tests (generated once per session in a tmp dir)."""

from __future__ import annotations

import pytest

from sgn.data.synthetic import make_synthetic_dataset


@pytest.fixture(scope="session")
def synthetic_small(tmp_path_factory):
    """'small' preset (128x128x16 grid, 96x320 images): train 00, val 08, test 11; 6 frames."""
    root = tmp_path_factory.mktemp("syn_small")
    cfg = make_synthetic_dataset(root, ["00", "08", "11"], frames=6, seed=3, preset="small")
    return root, cfg


@pytest.fixture(scope="session")
def synthetic_temporal(tmp_path_factory):
    """'tiny' preset (64x64x8), 16 frames so that keyframe 15 has all SGN-T offsets in range."""
    root = tmp_path_factory.mktemp("syn_tiny")
    cfg = make_synthetic_dataset(root, ["00"], frames=16, seed=1, preset="tiny")
    return root, cfg
