"""The real Middlebury dino at 80x60, and its damaged variants: the inputs of the check's tests
(tests/crossview/test_check.py, test_check_robust.py)."""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from crossview.datasets.middlebury import load_ring, write_rig_folder

SIZE = (80, 60)
# Four neighbouring views of the ring; the damaged rig folder erases the top half of the second's mask.
VIEWS = ["dinoSR0007", "dinoSR0008", "dinoSR0009", "dinoSR0010"]


@functools.lru_cache(maxsize=1)
def small_dino(folder: Path):
    return load_ring(folder / "dinoSparseRing").resized(SIZE)


def turned(camera, degrees: float):
    """The camera panned by ``degrees`` about its own center (its y axis)."""
    a = np.radians(degrees)
    Rd = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    return camera.replace(R=Rd @ camera.R, t=Rd @ camera.t)


def top_half_erased(mask: np.ndarray) -> np.ndarray:
    rows = np.flatnonzero(mask.any(axis=1))
    out = mask.copy()
    out[: int(rows.mean())] = False
    return out


def damaged_rig_folder(middlebury_dir: Path, out: Path) -> Path:
    """A rig folder of the small dino's VIEWS with dinoSR0008's mask top half erased."""
    dino = small_dino(middlebury_dir)
    damaged = dino.__class__(dino.name, dino.folder, dino.rig, dino.images,
                             dict(dino.masks, dinoSR0008=top_half_erased(dino.masks["dinoSR0008"])),
                             dino.good)
    return write_rig_folder(damaged, out, cameras=VIEWS)
