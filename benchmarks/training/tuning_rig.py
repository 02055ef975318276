"""The rig the small training benchmarks run on when given none: a synthetic dome of 16 cameras x
4 frames at 160x120, seed 0 (the seed settings are chosen on; docs/reproduction.md uses seed 1)."""
from __future__ import annotations

import tempfile
from pathlib import Path


def tuning_rig(rig: str | None = None) -> str:
    """``rig`` when given, else a freshly written seed-0 dome rig folder (a temporary folder)."""
    if rig is not None:
        return rig
    from crossview.synth import make_scene

    out = str(Path(tempfile.mkdtemp()) / "dome")
    make_scene(rig="dome", cameras=16, frames=4, size=(160, 120), seed=0).write(out)
    return out
