"""Shared fixtures for the vgrav test suite."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

DATA_DIR = Path(__file__).parent / "data"


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator: every random test is reproducible."""
    return np.random.default_rng(20261214)


@pytest.fixture
def data_dir() -> Path:
    return DATA_DIR
