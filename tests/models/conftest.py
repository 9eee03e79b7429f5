"""Fixtures of the model tests: the sgn_tiny config (batches: tests.helpers)."""

from __future__ import annotations

import pytest

from sgn.models import load_config
from tests.helpers import TINY_CONFIG


@pytest.fixture(scope="session")
def tiny_cfg() -> dict:
    return load_config(TINY_CONFIG)
