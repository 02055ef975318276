"""Pages of runs for listings: only the columns a summary shows (no spec, no log tail), by cursor,
and what a live runs table shows beside them (the last loss, iteration and evaluation IoU, the
worker's name), so a page of 200 runs is one query, not one metrics request per run.

RunStore.list loads whole rows (spec included); a page of 100 summaries does not need them, and
the listing is what a browser polls."""
from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import select

from crossview.server.store.db import Database
from crossview.server.store.models import MetricPoint, Run, RunClaim, Worker
from crossview.server.store.runs import run_filters

LOSS, IOU = "loss/total", "metric/iou"


@dataclass(frozen=True)
class RunSummary:
    """A run as a listing shows it. ``iteration``/``loss`` are those of its last ``loss/total`` point,
    ``eval_iou`` its last ``metric/iou`` point (None before the first); ``worker`` the name of the
    worker that took its current attempt (None while it never ran)."""

    id: int
    comparison_id: int | None
    rig_id: int
    manifest_hash: str
    method: str
    labeled_cameras: list[str]
    state: str
    attempt: int
    created_at: datetime
    updated_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    result: dict | None
    lost_attempts: int
    iteration: int | None
    loss: float | None
    eval_iou: float | None
    worker: str | None


def _last(name: str, column):
    """The run's last point of ``name`` (a backwards range of the (run, name, iteration) key: one
    index seek per run on SQLite and Postgres)."""
    mp = MetricPoint
    return (select(column).where(mp.run_id == Run.id, mp.name == name).order_by(mp.iteration.desc()).limit(1)
            .correlate(Run).scalar_subquery())


def _worker_name():
    """The worker of the run's current attempt, from the claim log (unique (run, attempt)); the
    run's lease is cleared when it finishes, the claim is not."""
    return (select(Worker.name).join(RunClaim, RunClaim.worker_id == Worker.id)
            .where(RunClaim.run_id == Run.id, RunClaim.attempt == Run.attempt).limit(1)
            .correlate(Run).scalar_subquery())


SUMMARY_COLUMNS = (Run.id, Run.comparison_id, Run.rig_id, Run.manifest_hash, Run.method, Run.labeled_cameras,
                   Run.state, Run.attempt, Run.created_at, Run.updated_at, Run.started_at, Run.finished_at,
                   Run.result, Run.lost_attempts)


def run_summaries(db: Database, *, comparison_id: int | None = None, rig_id: int | None = None,
                  state: str | None = None, after: int | None = None, limit: int = 100) -> list[RunSummary]:
    """Runs in id order after the cursor ``after``."""
    query = select(*SUMMARY_COLUMNS, _last(LOSS, MetricPoint.iteration).label("iteration"),
                   _last(LOSS, MetricPoint.value).label("loss"), _last(IOU, MetricPoint.value).label("eval_iou"),
                   _worker_name().label("worker")).order_by(Run.id).limit(limit)
    query = run_filters(query, comparison_id=comparison_id, rig_id=rig_id, state=state, after=after)
    with db.read() as s:
        return [RunSummary(**{**row._mapping, "labeled_cameras": list(row.labeled_cameras)}) for row in s.execute(query)]
