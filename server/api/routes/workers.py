"""``GET /api/workers``: the workers that registered, for users (a worker's own side is routes/worker.py)."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from crossview.server.api.deps import ServicesDep, UserDep
from crossview.server.api.errors import ERRORS
from crossview.server.api.schemas.workers import WorkerListedRead, WorkerPage

router = APIRouter(prefix="/api/workers", tags=["workers"], responses=ERRORS)


@router.get("", response_model=WorkerPage)
def list_workers(services: ServicesDep, _: UserDep,
                 cursor: Annotated[int | None, Query(ge=0, le=2**31 - 1, description="next_cursor of the previous "
                                                     "page")] = None,
                 limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> WorkerPage:
    """Registered workers in id order, a page at a time: name, host, the device each trains on, torch."""
    from crossview.server.store.worker_runs import WorkerRunStore

    rows = WorkerRunStore(services.db, services.blobs).workers(after=cursor, limit=limit + 1)
    more = len(rows) > limit
    rows = rows[:limit]
    return WorkerPage(workers=[WorkerListedRead(id=w.id, name=w.name, host=w.host, device=w.device,
                                                torch_version=w.torch_version, registered_at=registered,
                                                last_seen_at=seen) for w, registered, seen in rows],
                      next_cursor=rows[-1][0].id if more else None)
