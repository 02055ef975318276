"""The worker protocol's shared shapes: the bodies that the server writes and the worker reads,
defined once.

The server and the worker never import each other (docs/architecture.md, "The pieces"), so a
shape both sides must agree on lives here, in the library both may import: the server's
response models derive from these (``server/api/schemas/worker.py``, which keeps their
``...Read`` names for its OpenAPI schema), and the worker parses the server's replies with them
(``worker/agent.py``). pydantic only: no FastAPI, nothing of the server.

Parsing ignores the fields a model does not declare (pydantic's default: a newer server may
send more), and ``Claim.live_url``, added later, has a default: a worker still reads the reply
of a server that sends none.
"""
from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel


class CheckpointRef(BaseModel):
    """A stored checkpoint: the run resumes from it (``url`` serves its bytes by sha256)."""

    iteration: int
    sha256: str
    size: int
    url: str


class Claim(BaseModel):
    """A claimed run: what to train (spec, manifest) and where to resume (checkpoint)."""

    run: int
    attempt: int
    recording_id: str
    segment: int
    spec: dict
    method: str
    labeled_cameras: list[str]
    manifest_hash: str
    manifest_url: str
    resume: CheckpointRef | None
    lease_expires_at: datetime | None
    lease_seconds: float
    heartbeat_seconds: float
    # crossview serve --live: the rerun gRPC proxy to tee the run's recording to (the file
    # recording and its chunks stay as they are); null when the server has no live view, and
    # absent from older servers' replies.
    live_url: str | None = None
