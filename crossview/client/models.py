"""What a crossview server answers, as frozen dataclasses: the fields its API documents
(server/api/schemas/), read from the JSON by name, times as ``datetime``, lists as tuples.

Each keeps the JSON it was read from as ``raw`` (what ``--json`` prints, and the fields a newer
server adds before this module names them). A field the server leaves out takes its default,
so an older server's answer still reads; ``of`` ignores fields it does not know.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, ClassVar

# A run stays in these states until a user moves it (server/core/run_states.py FINAL; the
# client speaks HTTP only, so it names them rather than importing the server's module).
FINAL_STATES = ("succeeded", "failed", "cancelled")
RUN_STATES = ("queued", "running", *FINAL_STATES)


def _time(value):
    return datetime.fromisoformat(value) if isinstance(value, str) else value


@dataclass(frozen=True)
class Model:
    """Base: ``Cls.of(json)`` reads the fields the class names; nested ones through ``NESTED``."""

    NESTED: ClassVar[dict[str, type]] = {}
    TIMES: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def of(cls, data: dict[str, Any]):
        values = {}
        for f in dataclasses.fields(cls):
            if f.name == "raw" or f.name not in data:
                continue
            value = data[f.name]
            if f.name in cls.NESTED and value is not None:
                kind = cls.NESTED[f.name]
                value = tuple(kind.of(v) for v in value) if isinstance(value, list) else kind.of(value)
            elif f.name in cls.TIMES:
                value = _time(value)
            elif isinstance(value, list):
                value = tuple(value)
            values[f.name] = value
        if any(f.name == "raw" for f in dataclasses.fields(cls)):
            values["raw"] = data
        return cls(**values)


@dataclass(frozen=True)
class Manifest(Model):
    """A rig's manifest: its version (1, 2, ... per change) and content hash."""

    version: int = 0
    hash: str = ""


@dataclass(frozen=True)
class Rig(Model):
    NESTED = {"manifest": Manifest}
    TIMES = ("created_at", "updated_at")

    id: int = 0
    name: str = ""
    manifest: Manifest = field(default_factory=Manifest)
    roi: dict | None = None
    cameras: int = 0
    frames: int = 0
    images: int = 0
    masks: int = 0
    # A rig of several subject classes: ({"id": 1, "name": ..., "color": [r, g, b]}, ...); () for one.
    classes: tuple[dict, ...] = ()
    created_at: datetime | None = None
    updated_at: datetime | None = None
    raw: dict = field(default_factory=dict, repr=False, compare=False)


@dataclass(frozen=True)
class Run(Model):
    """A run: as listed (loss, iteration, eval IoU, worker) or as read alone (spec, error, result)."""

    TIMES = ("created_at", "updated_at", "started_at", "finished_at", "lease_expires_at")

    id: int = 0
    comparison_id: int | None = None
    rig_id: int = 0
    manifest_hash: str = ""
    method: str = ""
    labeled: int = 0
    labeled_cameras: tuple[str, ...] = ()
    state: str = ""
    attempt: int = 0
    # How many attempts lost their worker (a lapsed lease) and the server's cap, after which the
    # run fails (docs/security/attempts.md).
    lost_attempts: int = 0
    max_attempts: int = 0
    created_at: datetime | None = None
    updated_at: datetime | None = None
    started_at: datetime | None = None
    finished_at: datetime | None = None
    iou: float | None = None
    pixel_acc: float | None = None
    # GET /api/runs (a page of the runs table)
    iteration: int | None = None
    loss: float | None = None
    eval_iou: float | None = None
    worker: str | None = None
    # GET /api/runs/{run}
    spec: dict | None = None
    manifest_id: int | None = None
    lease_owner: int | None = None
    lease_expires_at: datetime | None = None
    error: str | None = None
    result: dict | None = None
    # Set when a stored result cannot be read (result is then None; docs/security/results.md).
    result_error: str | None = None
    recording_url: str | None = None
    live_url: str | None = None
    raw: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def finished(self) -> bool:
        return self.state in FINAL_STATES


@dataclass(frozen=True)
class Comparison(Model):
    NESTED = {"runs": Run}
    TIMES = ("created_at",)

    id: int = 0
    name: str = ""
    rig_id: int = 0
    manifest_version: int = 0
    manifest_hash: str = ""
    base_spec: dict = field(default_factory=dict)
    methods: tuple[str, ...] = ()
    labeled: tuple[int, ...] = ()
    created_at: datetime | None = None
    states: dict = field(default_factory=dict)
    finished: bool = False
    runs: tuple[Run, ...] = ()
    raw: dict = field(default_factory=dict, repr=False, compare=False)


@dataclass(frozen=True)
class Cell(Model):
    """One cell of Table 1: a run's scores (null until it succeeded) and per-camera scores."""

    method: str = ""
    labeled: int = 0
    labeled_cameras: tuple[str, ...] = ()
    run: int = 0
    state: str = ""
    iou: float | None = None
    pixel_acc: float | None = None
    iou_full: float | None = None
    pixel_acc_full: float | None = None
    views: int | None = None
    per_camera: dict = field(default_factory=dict)
    # Set when the run's stored result cannot be read (its scores are then None).
    result_error: str | None = None


@dataclass(frozen=True)
class Results(Model):
    """The paper's Table 1 of a comparison; ``table`` as ``crossview compare`` prints it."""

    NESTED = {"cells": Cell}

    comparison: int = 0
    methods: tuple[str, ...] = ()
    labeled: tuple[int, ...] = ()
    complete: bool = False
    rows: tuple[dict, ...] = ()
    cells: tuple[Cell, ...] = ()
    table: str = ""
    raw: dict = field(default_factory=dict, repr=False, compare=False)

    def cell(self, method: str, labeled: int) -> Cell:
        for c in self.cells:
            if (c.method, c.labeled) == (method, labeled):
                return c
        raise KeyError(f"comparison {self.comparison} has no cell {method} L{labeled}")


@dataclass(frozen=True)
class Series(Model):
    """One metric series, at most ``max_points`` buckets, each bucket's last iteration and value."""

    name: str = ""
    count: int = 0
    downsampled: bool = False
    iteration: tuple[int, ...] = ()
    value: tuple[float | None, ...] = ()
    min: tuple[float | None, ...] = ()
    max: tuple[float | None, ...] = ()


@dataclass(frozen=True)
class Metrics(Model):
    NESTED = {"series": Series}

    run: int = 0
    max_points: int = 0
    series: tuple[Series, ...] = ()
    raw: dict = field(default_factory=dict, repr=False, compare=False)

    def __getitem__(self, name: str) -> Series:
        for s in self.series:
            if s.name == name:
                return s
        raise KeyError(f"run {self.run} has no metric {name!r} (it has {', '.join(s.name for s in self.series)})")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.series)


@dataclass(frozen=True)
class Check(Model):
    """The server's calibration-and-mask check of one manifest and frame (``crossview check``)."""

    NESTED = {"manifest": Manifest}

    manifest: Manifest = field(default_factory=Manifest)
    frame: int = 0
    state: str = ""
    done: int = 0
    total: int = 0
    passed: bool | None = None
    size: tuple[int, ...] | None = None
    threshold: float | None = None
    views: tuple[dict, ...] | None = None
    error: str | None = None
    raw: dict = field(default_factory=dict, repr=False, compare=False)


@dataclass(frozen=True)
class Pulled:
    """What :meth:`crossview.client.Client.pull` wrote: each file by its name, and what the run
    does not have yet, with the server's reason."""

    run: Run
    folder: Path
    files: dict[str, Path]
    missing: dict[str, str]

    def as_json(self) -> dict:
        return {"run": self.run.id, "state": self.run.state, "folder": str(self.folder),
                "files": {k: str(v) for k, v in self.files.items()}, "missing": self.missing}
