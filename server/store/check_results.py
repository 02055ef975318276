"""Kept results of the calibration-and-mask check, one per (manifest, frame)."""
from __future__ import annotations

from sqlalchemy import delete, select, update
from sqlalchemy.exc import IntegrityError

from crossview.server.store.db import Database
from crossview.server.core.domain import CheckRecord
from crossview.server.store.models import CheckResult, utcnow


def _record(row: CheckResult) -> CheckRecord:
    return CheckRecord(row.manifest_id, row.frame, row.state, row.done, row.total, row.result, row.error)


class CheckStore:
    def __init__(self, db: Database):
        self.db = db

    def get(self, manifest_id: int, frame: int) -> CheckRecord | None:
        with self.db.read() as s:
            row = s.scalars(select(CheckResult).where(CheckResult.manifest_id == manifest_id,
                                                      CheckResult.frame == frame)).one_or_none()
            return _record(row) if row else None

    def get_or_queue(self, manifest_id: int, frame: int, total: int) -> tuple[CheckRecord, bool]:
        """The check of (manifest, frame); queued now if there was none (then ``True``)."""
        try:
            with self.db.write() as s:
                row = s.scalars(select(CheckResult).where(CheckResult.manifest_id == manifest_id,
                                                          CheckResult.frame == frame)).one_or_none()
                if row is not None:
                    return _record(row), False
                now = utcnow()
                row = CheckResult(manifest_id=manifest_id, frame=frame, state="queued", done=0, total=total,
                                  created_at=now, updated_at=now)
                s.add(row)
                s.flush()
                return _record(row), True
        except IntegrityError:  # another request queued it first
            return self.get(manifest_id, frame), False

    def progress(self, manifest_id: int, frame: int, done: int, total: int) -> None:
        with self.db.write() as s:
            s.execute(update(CheckResult).where(CheckResult.manifest_id == manifest_id, CheckResult.frame == frame)
                      .values(state="running", done=done, total=total, updated_at=utcnow()))

    def finish(self, manifest_id: int, frame: int, result: dict | None, error: str | None) -> None:
        with self.db.write() as s:
            s.execute(update(CheckResult).where(CheckResult.manifest_id == manifest_id, CheckResult.frame == frame)
                      .values(state="done" if error is None else "failed", result=result, error=error,
                              updated_at=utcnow()))

    def forget_unfinished(self) -> int:
        """At start-up: checks a previous process left queued or running are dropped (asked again, they rerun)."""
        with self.db.write() as s:
            return s.execute(delete(CheckResult).where(CheckResult.state.in_(("queued", "running")))).rowcount
