"""Pages of runs for listings: only the columns a summary shows (no spec, no log tail), by cursor.

RunStore.list loads whole rows (spec included); a page of 100 summaries does not need them, and
the listing is what a browser polls."""
from __future__ import annotations

from sqlalchemy import select

from server.db import Database
from server.models import Run

SUMMARY_COLUMNS = (Run.id, Run.comparison_id, Run.rig_id, Run.manifest_hash, Run.method, Run.labeled_cameras,
                   Run.state, Run.attempt, Run.created_at, Run.updated_at, Run.started_at, Run.finished_at,
                   Run.result)


def run_summaries(db: Database, *, comparison_id: int | None = None, state: str | None = None,
                  after: int | None = None, limit: int = 100) -> list[dict]:
    """Runs in id order after the cursor ``after``, as mappings of SUMMARY_COLUMNS."""
    query = select(*SUMMARY_COLUMNS).order_by(Run.id).limit(limit)
    if comparison_id is not None:
        query = query.where(Run.comparison_id == comparison_id)
    if state is not None:
        query = query.where(Run.state == state)
    if after is not None:
        query = query.where(Run.id > after)
    with db.read() as s:
        return [dict(row._mapping) for row in s.execute(query)]
