"""A rig: named cameras plus the world box (ROI) that holds the subject."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Sequence

import numpy as np

from crossview.errors import CalibrationError
from crossview.geometry.camera import Camera
from crossview.names import NAME_RULE, name_problem


@dataclass(frozen=True)
class ROI:
    """Axis-aligned world box ``[min, max]`` holding the subject."""

    min: np.ndarray
    max: np.ndarray

    def __post_init__(self) -> None:
        try:
            lo = np.asarray(self.min, dtype=np.float64).reshape(-1)
            hi = np.asarray(self.max, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError, OverflowError) as exc:  # OverflowError: an int past a float's range
            raise CalibrationError(None, "roi", f"not numeric ({exc})") from None
        if lo.shape != (3,) or hi.shape != (3,):
            raise CalibrationError(None, "roi", f"min and max must be 3-vectors, got {lo.shape} and {hi.shape}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise CalibrationError(None, "roi", "contains NaN or infinite values")
        if np.any(hi <= lo):
            raise CalibrationError(None, "roi", f"max must exceed min on every axis, got {lo.tolist()} .. {hi.tolist()}")
        object.__setattr__(self, "min", lo)
        object.__setattr__(self, "max", hi)

    @property
    def corners(self) -> np.ndarray:
        """(8, 3) box corners."""
        idx = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)])
        return np.where(idx == 1, self.max, self.min)

    def as_tuple(self) -> tuple[np.ndarray, np.ndarray]:
        return self.min, self.max

    def padded(self, fraction: float) -> "ROI":
        pad = (self.max - self.min) * fraction
        return ROI(self.min - pad, self.max + pad)

    def to_dict(self) -> dict:
        return {"min": self.min.tolist(), "max": self.max.tolist()}


@dataclass(frozen=True)
class Rig:
    """Named cameras (distinct names) and the ROI. The rig's name is a name too (crossview.names)."""

    name: str
    cameras: tuple[Camera, ...]
    roi: ROI | None = None
    # Subject class names, class id 1 first (crossview.classes); () is one class, as before classes.
    classes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        problem = name_problem(self.name)
        if problem is not None:
            raise CalibrationError(None, "name", f"not a name ({problem}); {NAME_RULE}")
        cameras = tuple(self.cameras)
        seen: set[str] = set()
        for cam in cameras:
            if cam.name in seen:
                raise CalibrationError(cam.name, "name", "duplicate camera name")
            seen.add(cam.name)
        if not cameras:
            raise CalibrationError(None, "cameras", "a rig needs at least one camera")
        object.__setattr__(self, "cameras", cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self.cameras)

    def __len__(self) -> int:
        return len(self.cameras)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def camera(self, name: str) -> Camera:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"rig {self.name!r} has no camera {name!r} (cameras: {', '.join(self.names)})")

    def subset(self, names: Sequence[str]) -> "Rig":
        return Rig(self.name, tuple(self.camera(n) for n in names), self.roi, self.classes)

    def with_roi(self, roi: ROI) -> "Rig":
        return Rig(self.name, self.cameras, roi, self.classes)
