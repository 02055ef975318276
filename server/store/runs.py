"""Runs, their claims and their metric points.

A run's life is defined in server/core/run_states.py (states, moves, the lease rule); here every
move is made by :func:`move_run`, a conditional ``UPDATE ... WHERE id = ? AND state IN (the move's
sources)`` (and, for a worker's moves, ``AND lease_owner = ? AND attempt = ?``), so two workers can
never both hold a run and a worker that lost its lease cannot write; when it matches nothing, the
one read of the row that follows says why.

Claims: on SQLite the write transaction (BEGIN IMMEDIATE) already serializes writers, and the
UPDATE re-checks the state; on Postgres the candidate row is picked with ``FOR UPDATE SKIP
LOCKED``, so concurrent claimers take different runs without waiting.
"""
from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Sequence

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from crossview.server.store.db import Database
from crossview.server.core.domain import NewRun, NotFound, RunRecord
from crossview.server.core.run_states import (FINAL, HOLD, INITIAL, LEASED, TRANSITIONS, WORKER_ENDS, Refused, RunState,
                                    Transition, lost_error)
from crossview.server.core.settings import DEFAULT_MAX_ATTEMPTS
from crossview.server.store.models import MetricPoint, Run, RunClaim, Worker, utcnow

__all__ = ["Lapsed", "NewRun", "RunStore", "move_run", "run_record", "run_filters"]

CLAIM, CANCEL, RETRY, REQUEUE, ABANDON = (TRANSITIONS[n] for n in ("claim", "cancel", "retry", "requeue", "abandon"))


@dataclass(frozen=True)
class Lapsed:
    """What one sweep of lapsed leases did: the runs it requeued, and those it abandoned (failed:
    they had lost ``max_attempts`` attempts)."""

    requeued: list[int]
    abandoned: list[int]


def run_record(row: Run) -> RunRecord:
    return RunRecord(id=row.id, comparison_id=row.comparison_id, rig_id=row.rig_id, manifest_id=row.manifest_id,
                     manifest_hash=row.manifest_hash, spec=row.spec, method=row.method,
                     labeled_cameras=list(row.labeled_cameras), state=row.state, attempt=row.attempt,
                     lease_owner=row.lease_owner, lease_expires_at=row.lease_expires_at, created_at=row.created_at,
                     updated_at=row.updated_at, started_at=row.started_at, finished_at=row.finished_at,
                     error=row.error, result=row.result, lost_attempts=row.lost_attempts)


def move_run(s: Session, run_id: int, move: Transition, values: dict | None = None, *,
             lease: tuple[int, int] | None = None, where: Sequence = (), now: datetime | None = None) -> Run:
    """Make ``move`` on the run in the caller's transaction and return its row:

        UPDATE runs SET state = <target>, ... WHERE id = <run_id> AND state IN (<sources>)
            [AND lease_owner = <worker> AND attempt = <attempt>]   (a leased move; lease = (worker, attempt))
            [AND <where>] RETURNING *

    When it matched nothing, one read of the row says why: NotFound, or Refused with the move's
    reason (wrong state, or the lease rule's: cancelled, finished, lapsed, taken over).

    Beside ``values``, a move writes what follows from it: ``updated_at``; ``finished_at`` when it
    enters a final state (cleared when it leaves one); no lease once it leaves the leased state; the
    end of the attempt in the claim log (``move.outcome``). Without ``values`` (``HOLD``: a write
    beside the run, a metric batch or a chunk) nothing is written; the row is only locked (SELECT
    ... FOR UPDATE on Postgres; SQLite's BEGIN IMMEDIATE already holds the write lock)."""
    worker, attempt = lease if lease is not None else (None, None)
    match = [Run.id == run_id, Run.state.in_(move.from_states), *where]
    if move.lease:
        match += [Run.lease_owner == worker, Run.attempt == attempt]
    now = now or utcnow()
    if values is None:
        row = s.scalars(select(Run).where(*match).with_for_update()).one_or_none()
    else:
        row = s.scalars(update(Run).where(*match).values({**_follows(move, now), **values}).returning(Run),
                        execution_options={"populate_existing": True}).one_or_none()
    if row is not None:
        if move.outcome is not None:
            s.execute(update(RunClaim).where(RunClaim.run_id == run_id, RunClaim.attempt == row.attempt,
                                             RunClaim.ended_at.is_(None)).values(ended_at=now, outcome=move.outcome))
        return row
    row = s.get(Run, run_id, populate_existing=True)
    if row is None:
        raise NotFound(f"run {run_id} not found")
    why = move.refusal(run_id, row.state, row.attempt, row.lease_owner, worker, attempt)
    raise Refused(why or f"run {run_id}: changed while being {move.verb}; retry", row.state, row.attempt)


def _follows(move: Transition, now: datetime) -> dict:
    """The columns a move sets beside its own values (see move_run)."""
    values = {"state": move.target.value, "updated_at": now}
    if move.target in FINAL:
        values["finished_at"] = now
    elif any(state in FINAL for state in move.sources):
        values["finished_at"] = None
    if LEASED in move.sources and move.target != LEASED:
        values.update(lease_owner=None, lease_expires_at=None)
    return values


def run_filters(query, *, comparison_id: int | None = None, rig_id: int | None = None, state: str | None = None,
                after: int | None = None):
    """A listing's filters: the comparison, the rig, the state, and the cursor ``after`` (the last id
    of the previous page)."""
    if rig_id is not None:
        query = query.where(Run.rig_id == rig_id)
    if comparison_id is not None:
        query = query.where(Run.comparison_id == comparison_id)
    if state is not None:
        query = query.where(Run.state == state)
    if after is not None:
        query = query.where(Run.id > after)
    return query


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
                    state=INITIAL.value, attempt=0, created_at=now, updated_at=now) for r in runs]
        session.add_all(rows)
        session.flush()
        return [run_record(r) for r in rows]

    def get(self, run_id: int) -> RunRecord:
        with self.db.read() as s:
            row = s.get(Run, run_id)
            if row is None:
                raise NotFound(f"run {run_id} not found")
            return run_record(row)

    def list(self, *, comparison_id: int | None = None, rig_id: int | None = None, state: str | None = None,
             after: int | None = None, limit: int = 100) -> list[RunRecord]:
        """Runs in id order; ``after`` is the cursor (the last id of the previous page)."""
        query = run_filters(select(Run).order_by(Run.id).limit(limit), comparison_id=comparison_id, rig_id=rig_id,
                            state=state, after=after)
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
            pick = select(Run.id).where(Run.state.in_(CLAIM.from_states)) \
                .order_by(Run.id).limit(1)
            if s.get_bind().dialect.name == "postgresql":
                pick = pick.with_for_update(skip_locked=True)
            run_id = s.scalar(pick)
            if run_id is None:
                return None
            try:
                row = move_run(s, run_id, CLAIM, {"attempt": Run.attempt + 1, "lease_owner": worker_id,
                                                  "lease_expires_at": now + timedelta(seconds=lease_seconds),
                                                  "started_at": now, "error": None}, now=now)
            except (NotFound, Refused):
                return None
            s.add(RunClaim(run_id=run_id, worker_id=worker_id, attempt=row.attempt, claimed_at=now))
            s.execute(update(Worker).where(Worker.id == worker_id).values(last_seen_at=now))
            return run_record(row)

    def heartbeat(self, run_id: int, worker_id: int, attempt: int, lease_seconds: float,
                  now: datetime | None = None) -> str:
        """Renew the lease; returns the run's state. ``cancelled`` tells the worker to stop.

        Raises Refused (a Conflict) naming why when the worker no longer holds the run.
        """
        now = now or utcnow()
        with self.db.write() as s:
            try:
                move_run(s, run_id, HOLD, {"lease_expires_at": now + timedelta(seconds=lease_seconds)},
                         lease=(worker_id, attempt), now=now)
            except Refused as refused:
                if refused.state == RunState.CANCELLED and refused.attempt == attempt:
                    return RunState.CANCELLED.value
                raise
            s.execute(update(Worker).where(Worker.id == worker_id).values(last_seen_at=now))
            return LEASED.value

    def finish(self, run_id: int, worker_id: int, attempt: int, state: str, *, result: dict | None = None,
               error: str | None = None, now: datetime | None = None) -> RunRecord:
        """running -> succeeded | failed, by the worker that holds the lease."""
        if state not in WORKER_ENDS:
            raise ValueError(f"state: expected one of {tuple(WORKER_ENDS)}, got {state!r}")
        with self.db.write() as s:
            return run_record(move_run(s, run_id, WORKER_ENDS[state], {"result": result, "error": error},
                                       lease=(worker_id, attempt), now=now))

    def cancel(self, run_id: int, now: datetime | None = None) -> RunRecord:
        """queued | running -> cancelled. A running worker learns it from its next heartbeat."""
        with self.db.write() as s:
            return run_record(move_run(s, run_id, CANCEL, {}, now=now))

    def retry(self, run_id: int, now: datetime | None = None) -> RunRecord:
        """failed | cancelled -> queued (a user's decision; a failure is never retried on its own).
        The count of lost attempts starts again."""
        with self.db.write() as s:
            return run_record(move_run(s, run_id, RETRY, {"error": None, "lost_attempts": 0}, now=now))

    def sweep_lapsed(self, now: datetime | None = None, max_attempts: int = DEFAULT_MAX_ATTEMPTS) -> Lapsed:
        """Each running run whose lease expired lost an attempt: it goes back to the queue, or, at
        its ``max_attempts``-th lost attempt, is abandoned (failed, the error naming why)."""
        now = now or utcnow()
        requeued, abandoned = [], []
        with self.db.write() as s:
            lapsed = s.execute(select(Run.id, Run.attempt, Run.lost_attempts, Run.lease_owner, Run.lease_expires_at)
                               .where(Run.state.in_(REQUEUE.from_states), Run.lease_expires_at < now)).all()
            for run_id, attempt, lost, owner, expired in lapsed:
                # Conditional on what was read: a lease renewed, or a run moved on, since the select is left.
                where = (Run.attempt == attempt, Run.lost_attempts == lost, Run.lease_expires_at < now)
                values = {"lost_attempts": lost + 1}
                if lost + 1 >= max_attempts:
                    move, into = ABANDON, abandoned
                    values["error"] = lost_error(lost + 1, max_attempts, attempt, owner, expired)
                else:
                    move, into = REQUEUE, requeued
                try:
                    move_run(s, run_id, move, values, where=where, now=now)
                except (NotFound, Refused):
                    continue
                into.append(run_id)
        return Lapsed(requeued, abandoned)

    def requeue_lapsed(self, now: datetime | None = None, max_attempts: int = DEFAULT_MAX_ATTEMPTS) -> list[int]:
        """:meth:`sweep_lapsed`, answering the ids it requeued."""
        return self.sweep_lapsed(now, max_attempts).requeued

    def claims(self, run_id: int) -> list[tuple[int, int | None, str | None]]:
        """The claim log of a run: (attempt, worker id, outcome) in order."""
        with self.db.read() as s:
            return [tuple(r) for r in s.execute(select(RunClaim.attempt, RunClaim.worker_id, RunClaim.outcome)
                                                 .where(RunClaim.run_id == run_id).order_by(RunClaim.attempt))]

    # ---------------------------------------------------------------- metrics
    def metrics(self, run_id: int, names: Sequence[str] | None = None) -> dict[str, list[tuple[int, float]]]:
        """Every stored point by name; a worker writes them (server/store/worker_runs.py, add_metrics)."""
        query = select(MetricPoint.name, MetricPoint.iteration, MetricPoint.value).where(MetricPoint.run_id == run_id)
        if names:
            query = query.where(MetricPoint.name.in_(list(names)))
        out: dict[str, list[tuple[int, float]]] = {}
        with self.db.read() as s:
            for name, iteration, value in s.execute(query.order_by(MetricPoint.name, MetricPoint.iteration)):
                out.setdefault(name, []).append((iteration, value))
        return out
