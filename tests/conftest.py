"""Shared fixtures. Data in ../shared/data is read in place; tests needing it skip without it."""
from __future__ import annotations

import os
import random
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("CROSSVIEW_SHARED_DATA", REPO.parent / "shared" / "data"))
MIDDLEBURY = SHARED_DATA / "middlebury"

# Two cores, two xdist workers: one torch thread each keeps them from fighting.
torch.set_num_threads(1)

# Every test starts from random state derived from its own name, so a CI run repeats exactly
# whichever xdist worker takes the test and in whichever order. Set CROSSVIEW_TEST_SEED to draw
# other inputs: the properties must hold for any of them, and a sweep over seeds finds the
# tolerances that only held by luck.
TEST_SEED = int(os.environ.get("CROSSVIEW_TEST_SEED", "0"))


def pytest_collection_modifyitems(config, items):
    """Order and group the tests for the two xdist workers (pyproject's ``--dist loadgroup``).

    - The tests of a module that use a module-scoped fixture (a server with workers, a built wheel,
      a trained model) form one ``xdist_group``, so one worker builds that fixture once; spread
      over both, as ``--dist load`` spreads neighbours, each worker built its own copy.
    - The modules holding a test marked ``slow`` go first (whole, in their order, so no module is
      split and none builds its module fixtures twice), so the longest tests start while the
      other worker still has short ones to fill in with, and no long one is left for the end.
    """
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        if info is not None and any(fixture.scope == "module" for definitions in info.name2fixturedefs.values()
                                    for fixture in definitions):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))
    slow_modules = {item.nodeid.split("::")[0] for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.nodeid.split("::")[0] not in slow_modules)


@pytest.fixture(autouse=True)
def _seed_random_state(request):
    seed = zlib.crc32(f"{TEST_SEED}:{request.node.nodeid}".encode())
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


@pytest.fixture
def middlebury_dir() -> Path:
    if not (MIDDLEBURY / "dinoSparseRing" / "dinoSR_par.txt").exists():
        pytest.skip(f"Middlebury data not found at {MIDDLEBURY} (set CROSSVIEW_SHARED_DATA); CI always has it")
    return MIDDLEBURY
