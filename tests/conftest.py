"""Shared fixtures. Data in ../shared/data is read in place; tests needing it skip without it."""
from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("CROSSVIEW_SHARED_DATA", REPO.parent / "shared" / "data"))
MIDDLEBURY = SHARED_DATA / "middlebury"

# Two cores, two xdist workers: one torch thread each keeps them from fighting.
torch.set_num_threads(1)


@pytest.fixture
def middlebury_dir() -> Path:
    if not (MIDDLEBURY / "dinoSparseRing" / "dinoSR_par.txt").exists():
        pytest.skip(f"Middlebury data not found at {MIDDLEBURY} (set CROSSVIEW_SHARED_DATA); CI always has it")
    return MIDDLEBURY
