"""``GET /api/workers``: the registered workers as users see them (server/api/routes/workers.py)."""
from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, Field


class WorkerListedRead(BaseModel):
    id: int
    name: str
    host: str
    device: str = Field(description="what the worker trains on, as it reported it: cpu (...) or cuda:N (the GPU's "
                                    "name), and CUDA_VISIBLE_DEVICES when it was pinned (crossview serve --gpus)")
    torch_version: str
    registered_at: datetime
    last_seen_at: datetime = Field(description="its last registration, claim or heartbeat")


class WorkerPage(BaseModel):
    workers: list[WorkerListedRead]
    next_cursor: int | None = Field(description="pass as ?cursor= for the next page; null on the last page")
