"""What the stores return: plain frozen dataclasses, never ORM rows (docs/architecture.md, "House style").

Cameras come back as the library's :class:`crossview.geometry.Camera`, validated on the way in.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime

from crossview.geometry import Camera, ROI


class DomainError(Exception):
    """Base of the errors stores and services raise; routes turn them into HTTP answers."""

    def __init__(self, detail):
        super().__init__(detail if isinstance(detail, str) else repr(detail))
        self.detail = detail


class NotFound(DomainError):
    pass


class Conflict(DomainError):
    pass


class Invalid(DomainError):
    """Well-formed request, bad content (422); ``detail`` names the field or file."""


class TooLarge(DomainError):
    pass


@dataclass(frozen=True)
class ImageEntry:
    camera: str
    frame: int
    sha256: str
    thumbnail_sha256: str
    width: int
    height: int


@dataclass(frozen=True)
class MaskEntry:
    camera: str
    frame: int
    sha256: str
    pixels: int
    source: str
    # The view's ignored pixels (a 0/255 PNG blob, 255 = counted by no loss or metric) and how
    # many; None where every pixel counts (docs/service.md "Ignored pixels").
    ignore_sha256: str | None = None
    ignore_pixels: int | None = None


@dataclass(frozen=True)
class Manifest:
    """One version of a rig: what a run trains on. ``hash`` identifies its content."""

    id: int
    rig_id: int
    version: int
    hash: str
    roi: ROI | None
    cameras: tuple[Camera, ...]
    images: tuple[ImageEntry, ...] = ()
    masks: tuple[MaskEntry, ...] = ()
    change: str = ""
    created_at: datetime | None = None
    # The rig's subject classes, class id 1 first (crossview/classes.py); () is one class. A
    # class rig's mask blobs are class maps (8-bit gray PNG, 0 background, k the k-th class).
    classes: tuple[str, ...] = ()

    def camera(self, name: str) -> Camera | None:
        return next((c for c in self.cameras if c.name == name), None)

    def image(self, camera: str, frame: int) -> ImageEntry | None:
        return next((i for i in self.images if i.camera == camera and i.frame == frame), None)

    def mask(self, camera: str, frame: int) -> MaskEntry | None:
        return next((m for m in self.masks if m.camera == camera and m.frame == frame), None)

    @property
    def frames(self) -> list[int]:
        return sorted({i.frame for i in self.images})


@dataclass(frozen=True)
class RigSummary:
    id: int
    name: str
    created_at: datetime
    updated_at: datetime
    manifest_version: int
    manifest_hash: str
    roi: ROI | None
    cameras: int
    frames: int
    images: int
    masks: int
    classes: tuple[str, ...] = ()


@dataclass(frozen=True)
class TokenInfo:
    id: int
    name: str
    role: str
    created_at: datetime


@dataclass(frozen=True)
class RunRef:
    """A run as another resource sees it (e.g. the 409 of deleting a rig)."""

    id: int
    state: str
    comparison_id: int | None = None


@dataclass(frozen=True)
class NewRun:
    """What queueing a run takes (server/store/runs.py, RunStore.create)."""

    rig_id: int
    manifest_id: int
    manifest_hash: str
    spec: dict
    method: str
    labeled_cameras: list[str]
    comparison_id: int | None = None


@dataclass(frozen=True, kw_only=True)
class RunRecord(NewRun):
    """A run as the store keeps it: what it was queued with, and where its life stands
    (server/core/run_states.py)."""

    id: int
    state: str
    attempt: int
    lease_owner: int | None
    lease_expires_at: datetime | None
    created_at: datetime
    updated_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    error: str | None
    result: dict | None = field(default=None)
    lost_attempts: int = 0  # attempts whose lease lapsed since it was queued or retried


@dataclass(frozen=True)
class CheckRecord:
    manifest_id: int
    frame: int
    state: str
    done: int
    total: int
    result: dict | None
    error: str | None


@dataclass(frozen=True)
class Cell:
    """One cell of a comparison's grid: a method at a set of labeled cameras, with its spec."""
    method: str
    labeled_cameras: list[str]
    spec: dict  # the validated ExperimentSpec, as JSON

    @property
    def labeled(self) -> int:
        return len(self.labeled_cameras)
