"""Runs, their claims and their metric points.

A run's ``state`` moves only by a conditional ``UPDATE ... WHERE state = ...`` (and, for a
worker's writes, ``AND lease_owner = ... AND attempt = ...``), checked by its row count, so two
workers can never both hold a run and a worker that lost its lease cannot write:

    queued --claim--> running --finish--> succeeded | failed
       |                 |--lease lapses--> queued (attempt n+1 resumes from the last checkpoint)
       +--cancel--> cancelled <--cancel--+          failed | cancelled --retry--> queued

Claims: on SQLite the write transaction (BEGIN IMMEDIATE) already serializes writers, and the
UPDATE re-checks ``state = 'queued'``; on Postgres the candidate row is picked with
``FOR UPDATE SKIP LOCKED``, so concurrent claimers take different runs without waiting.
"""
from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Iterable, Sequence

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from server.store.db import Database
from server.core.domain import Conflict, NotFound, RunRecord
from server.store.models import MetricPoint, Run, RunClaim, Worker, utcnow
from server.store.common import insert_ignoring_duplicates

FINAL_STATES = ("succeeded", "failed", "cancelled")


@dataclass(frozen=True)
class NewRun:
    rig_id: int
    manifest_id: int
    manifest_hash: str
    spec: dict
    method: str
    labeled_cameras: list[str]
    comparison_id: int | None = None


def run_record(row: Run) -> RunRecord:
    return RunRecord(row.id, row.comparison_id, row.rig_id, row.manifest_id, row.manifest_hash, row.spec,
                     row.method, list(row.labeled_cameras), row.state, row.attempt, row.lease_owner,
                     row.lease_expires_at, row.created_at, row.updated_at, row.started_at, row.finished_at,
                     row.error, row.result)


class RunStore:
    def __init__(self, db: Database):
        self.db = db

    # ---------------------------------------------------------------- create and read
    def create(self, runs: Sequence[NewRun], session: Session | None = None) -> list[RunRecord]:
        """Queue ``runs``, all in one transaction (pass ``session`` to join a larger one)."""
        if session is None:
            with self.db.write() as s:
                return self.create(runs, s)
        now = utcnow()
        rows = [Run(rig_id=r.rig_id, manifest_id=r.manifest_id, manifest_hash=r.manifest_hash, spec=r.spec,
                    method=r.method, labeled_cameras=list(r.labeled_cameras), comparison_id=r.comparison_id,
                    state="queued", attempt=0, created_at=now, updated_at=now) for r in runs]
        session.add_all(rows)
        session.flush()
        return [run_record(r) for r in rows]

    def get(self, run_id: int) -> RunRecord:
        with self.db.read() as s:
            row = s.get(Run, run_id)
            if row is None:
                raise NotFound(f"run {run_id} not found")
            return run_record(row)

    def list(self, *, comparison_id: int | None = None, state: str | None = None, after: int | None = None,
             limit: int = 100) -> list[RunRecord]:
        """Runs in id order; ``after`` is the cursor (the last id of the previous page)."""
        query = select(Run).order_by(Run.id).limit(limit)
        if comparison_id is not None:
            query = query.where(Run.comparison_id == comparison_id)
        if state is not None:
            query = query.where(Run.state == state)
        if after is not None:
            query = query.where(Run.id > after)
        with self.db.read() as s:
            return [run_record(r) for r in s.scalars(query)]

    # ---------------------------------------------------------------- the worker's side
    def register_worker(self, name: str, host: str = "", device: str = "", torch_version: str = "",
                        token_id: int | None = None) -> int:
        with self.db.write() as s:
            now = utcnow()
            row = Worker(name=name, host=host, device=device, torch_version=torch_version, token_id=token_id,
                         registered_at=now, last_seen_at=now)
            s.add(row)
            s.flush()
            return row.id

    def claim(self, worker_id: int, lease_seconds: float, now: datetime | None = None) -> RunRecord | None:
        """Give the oldest queued run to ``worker_id`` for ``lease_seconds``; None when none is queued."""
        now = now or utcnow()
        with self.db.write() as s:
            pick = select(Run.id).where(Run.state == "queued").order_by(Run.id).limit(1)
            if s.get_bind().dialect.name == "postgresql":
                pick = pick.with_for_update(skip_locked=True)
            run_id = s.scalar(pick)
            if run_id is None:
                return None
            done = s.execute(update(Run).where(Run.id == run_id, Run.state == "queued").values(
                state="running", attempt=Run.attempt + 1, lease_owner=worker_id,
                lease_expires_at=now + timedelta(seconds=lease_seconds), started_at=now, updated_at=now,
                error=None))
            if done.rowcount != 1:
                return None
            row = s.get(Run, run_id, populate_existing=True)
            s.add(RunClaim(run_id=run_id, worker_id=worker_id, attempt=row.attempt, claimed_at=now))
            s.execute(update(Worker).where(Worker.id == worker_id).values(last_seen_at=now))
            return run_record(row)

    def heartbeat(self, run_id: int, worker_id: int, attempt: int, lease_seconds: float,
                  now: datetime | None = None) -> str:
        """Renew the lease; returns the run's state. ``cancelled`` tells the worker to stop.

        Raises Conflict when the worker no longer holds the run (its lease was taken over).
        """
        now = now or utcnow()
        with self.db.write() as s:
            done = s.execute(update(Run).where(Run.id == run_id, Run.state == "running", Run.lease_owner == worker_id,
                                               Run.attempt == attempt)
                             .values(lease_expires_at=now + timedelta(seconds=lease_seconds), updated_at=now))
            if done.rowcount == 1:
                s.execute(update(Worker).where(Worker.id == worker_id).values(last_seen_at=now))
                return "running"
            row = s.get(Run, run_id)
            if row is None:
                raise NotFound(f"run {run_id} not found")
            if row.state == "cancelled" and row.attempt == attempt:
                return "cancelled"
            raise Conflict(f"run {run_id}: worker {worker_id} does not hold attempt {attempt} "
                           f"(state {row.state}, attempt {row.attempt})")

    def finish(self, run_id: int, worker_id: int, attempt: int, state: str, *, result: dict | None = None,
               error: str | None = None, now: datetime | None = None) -> RunRecord:
        """running -> succeeded | failed | cancelled, by the worker that holds the lease."""
        if state not in FINAL_STATES:
            raise ValueError(f"state: expected one of {FINAL_STATES}, got {state!r}")
        now = now or utcnow()
        with self.db.write() as s:
            done = s.execute(update(Run).where(Run.id == run_id, Run.state == "running",
                                               Run.lease_owner == worker_id, Run.attempt == attempt)
                             .values(state=state, result=result, error=error, finished_at=now, updated_at=now,
                                     lease_owner=None, lease_expires_at=None))
            if done.rowcount != 1:
                raise Conflict(f"run {run_id}: worker {worker_id} does not hold attempt {attempt}")
            self._end_claim(s, run_id, attempt, state, now)
            return run_record(s.get(Run, run_id, populate_existing=True))

    def cancel(self, run_id: int, now: datetime | None = None) -> RunRecord:
        """queued | running -> cancelled. A running worker learns it from its next heartbeat."""
        now = now or utcnow()
        with self.db.write() as s:
            row = s.get(Run, run_id)
            if row is None:
                raise NotFound(f"run {run_id} not found")
            done = s.execute(update(Run).where(Run.id == run_id, Run.state.in_(("queued", "running")))
                             .values(state="cancelled", finished_at=now, updated_at=now, lease_owner=None,
                                     lease_expires_at=None))
            if done.rowcount != 1:
                raise Conflict(f"run {run_id} is {row.state}; only a queued or running run can be cancelled")
            if row.attempt:
                self._end_claim(s, run_id, row.attempt, "cancelled", now)
            return run_record(s.get(Run, run_id, populate_existing=True))

    def retry(self, run_id: int, now: datetime | None = None) -> RunRecord:
        """failed | cancelled -> queued (a user's decision; a failure is never retried on its own)."""
        now = now or utcnow()
        with self.db.write() as s:
            row = s.get(Run, run_id)
            if row is None:
                raise NotFound(f"run {run_id} not found")
            done = s.execute(update(Run).where(Run.id == run_id, Run.state.in_(("failed", "cancelled")))
                             .values(state="queued", finished_at=None, updated_at=now, error=None))
            if done.rowcount != 1:
                raise Conflict(f"run {run_id} is {row.state}; only a failed or cancelled run can be retried")
            return run_record(s.get(Run, run_id, populate_existing=True))

    def requeue_lapsed(self, now: datetime | None = None) -> list[int]:
        """running runs whose lease expired go back to the queue; returns their ids."""
        now = now or utcnow()
        with self.db.write() as s:
            lapsed = s.execute(select(Run.id, Run.attempt).where(Run.state == "running",
                                                                 Run.lease_expires_at < now)).all()
            requeued = []
            for run_id, attempt in lapsed:
                done = s.execute(update(Run).where(Run.id == run_id, Run.state == "running", Run.attempt == attempt,
                                                   Run.lease_expires_at < now)
                                 .values(state="queued", lease_owner=None, lease_expires_at=None, updated_at=now))
                if done.rowcount == 1:
                    self._end_claim(s, run_id, attempt, "lease lapsed", now)
                    requeued.append(run_id)
            return requeued

    @staticmethod
    def _end_claim(s: Session, run_id: int, attempt: int, outcome: str, now: datetime) -> None:
        s.execute(update(RunClaim).where(RunClaim.run_id == run_id, RunClaim.attempt == attempt,
                                         RunClaim.ended_at.is_(None)).values(ended_at=now, outcome=outcome))

    def claims(self, run_id: int) -> list[tuple[int, int | None, str | None]]:
        """The claim log of a run: (attempt, worker id, outcome) in order."""
        with self.db.read() as s:
            return [tuple(r) for r in s.execute(select(RunClaim.attempt, RunClaim.worker_id, RunClaim.outcome)
                                                 .where(RunClaim.run_id == run_id).order_by(RunClaim.attempt))]

    # ---------------------------------------------------------------- metrics
    def add_metrics(self, run_id: int, points: Iterable[tuple[str, int, float]], *, worker_id: int | None = None,
                    attempt: int | None = None) -> None:
        """Store points; a (run, name, iteration) already stored is kept as it was (idempotent)."""
        rows = [{"run_id": run_id, "name": n, "iteration": int(i), "value": float(v)} for n, i, v in points]
        with self.db.write() as s:
            if worker_id is not None:
                holds = s.scalar(select(Run.id).where(Run.id == run_id, Run.state == "running",
                                                      Run.lease_owner == worker_id, Run.attempt == attempt))
                if holds is None:
                    raise Conflict(f"run {run_id}: worker {worker_id} does not hold attempt {attempt}")
            insert_ignoring_duplicates(s, MetricPoint, rows)

    def metrics(self, run_id: int, names: Sequence[str] | None = None) -> dict[str, list[tuple[int, float]]]:
        query = select(MetricPoint.name, MetricPoint.iteration, MetricPoint.value).where(MetricPoint.run_id == run_id)
        if names:
            query = query.where(MetricPoint.name.in_(list(names)))
        out: dict[str, list[tuple[int, float]]] = {}
        with self.db.read() as s:
            for name, iteration, value in s.execute(query.order_by(MetricPoint.name, MetricPoint.iteration)):
                out.setdefault(name, []).append((iteration, value))
        return out
