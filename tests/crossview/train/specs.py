"""Helpers of the spec tests: a valid spec from the fields a test cares about."""
from __future__ import annotations

from crossview.train.spec import ExperimentSpec

CAMERAS = [f"cam{i:02d}" for i in range(10)]


def make(**fields) -> ExperimentSpec:
    """An ExperimentSpec of ``fields``; a rig and two drawn labeled views unless given."""
    fields.setdefault("rig", "rigs/dome")
    if "labeled_cameras" not in fields:
        fields.setdefault("labeled_count", 2)
    return ExperimentSpec(**fields)
