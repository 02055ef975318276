"""Comparisons: a grid of runs on one manifest, created with all its runs in one transaction."""
from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Sequence

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

from crossview.server.store.db import Database
from crossview.server.core.domain import Cell, Conflict, Manifest, NotFound, RunRecord
from crossview.server.store.models import Comparison, RigManifest, Run, utcnow
from crossview.server.store.runs import NewRun, RunStore, run_record


@dataclass(frozen=True)
class ComparisonRecord:
    id: int
    name: str
    rig_id: int
    manifest_id: int
    manifest_version: int
    manifest_hash: str
    base_spec: dict
    methods: list[str]
    labeled: list[int]
    created_at: datetime
    runs: tuple[RunRecord, ...]


class ComparisonStore:
    def __init__(self, db: Database, runs: RunStore):
        self.db = db
        self.runs = runs

    def create(self, manifest: Manifest, name: str, base_spec: dict, cells: Sequence[Cell]) -> ComparisonRecord:
        """The comparison row and one queued run per cell, all or nothing."""
        methods = list(dict.fromkeys(c.method for c in cells))
        labeled = sorted({c.labeled for c in cells})
        try:
            with self.db.write() as s:
                row = Comparison(rig_id=manifest.rig_id, manifest_id=manifest.id, name=name, base_spec=base_spec,
                                 methods=methods, labeled=labeled, created_at=utcnow())
                s.add(row)
                s.flush()
                self.runs.create([NewRun(manifest.rig_id, manifest.id, manifest.hash, c.spec, c.method,
                                         c.labeled_cameras, comparison_id=row.id) for c in cells], session=s)
                s.flush()
                return self._load(s, row)
        except IntegrityError:
            # The rig (and with it the manifest) was deleted between validation and this write.
            raise Conflict(f"rig {manifest.rig_id} changed while the comparison was created; retry") from None

    @staticmethod
    def _load(s, row: Comparison) -> ComparisonRecord:
        manifest = s.get(RigManifest, row.manifest_id)
        runs = s.scalars(select(Run).where(Run.comparison_id == row.id).order_by(Run.id)).all()
        return ComparisonRecord(row.id, row.name, row.rig_id, row.manifest_id, manifest.version, manifest.hash,
                                row.base_spec, list(row.methods), list(row.labeled), row.created_at,
                                tuple(run_record(r) for r in runs))

    def get(self, comparison_id: int) -> ComparisonRecord:
        with self.db.read() as s:
            row = s.get(Comparison, comparison_id)
            if row is None:
                raise NotFound(f"comparison {comparison_id} not found")
            return self._load(s, row)

    def list(self, *, rig_id: int | None = None, after: int | None = None, limit: int = 50) -> list[ComparisonRecord]:
        query = select(Comparison).order_by(Comparison.id).limit(limit)
        if rig_id is not None:
            query = query.where(Comparison.rig_id == rig_id)
        if after is not None:
            query = query.where(Comparison.id > after)
        with self.db.read() as s:
            return [self._load(s, row) for row in s.scalars(query).all()]
