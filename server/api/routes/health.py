"""``GET /api/health``: 200 once the app is up, which is after the migrations ran."""
from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel

from crossview.server.store.db import current_revision
from crossview.server.api.deps import ServicesDep

router = APIRouter(tags=["health"])


class Health(BaseModel):
    status: str
    database: str
    revision: str | None


@router.get("/api/health", response_model=Health)
def health(services: ServicesDep) -> Health:
    return Health(status="ok", database=services.db.backend, revision=current_revision(services.db.engine))
