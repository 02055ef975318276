"""The tiny synthetic rig every training test runs on (written once per test session)."""
from __future__ import annotations

from pathlib import Path

import pytest

from tests.crossview.train.runs import write_rig


@pytest.fixture(scope="session")
def rig_dir(tmp_path_factory) -> Path:
    return write_rig(tmp_path_factory.mktemp("rig") / "dome")
