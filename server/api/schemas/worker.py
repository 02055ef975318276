"""Bodies of the worker-side API (server/api/routes/worker.py), separate Create / Read models."""
from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from server.core.run_states import WORKER_ENDS, RunState

Text100 = Annotated[str, Field(max_length=100)]


class WorkerRegister(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: Annotated[str, Field(min_length=1, max_length=100)]
    host: Annotated[str, Field(max_length=255)] = ""
    device: Text100 = ""
    torch_version: Text100 = ""


class WorkerRead(BaseModel):
    id: int
    name: str
    host: str
    device: str
    torch_version: str
    # How the worker should pace itself: renew the lease every heartbeat_seconds.
    lease_seconds: float
    heartbeat_seconds: float


class ClaimRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    worker: int


class CheckpointRefRead(BaseModel):
    iteration: int
    sha256: str
    size: int
    url: str


class ClaimRead(BaseModel):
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
    resume: CheckpointRefRead | None
    lease_expires_at: datetime | None
    lease_seconds: float
    heartbeat_seconds: float
    # crossview serve --live: the rerun gRPC proxy to tee the run's recording to (the file
    # recording and its chunks stay as they are); null when the server has no live view.
    live_url: str | None = None


class LeaseBody(BaseModel):
    """Who writes: the worker and the attempt it holds."""

    model_config = ConfigDict(extra="forbid")
    worker: int
    attempt: int


class HeartbeatRead(BaseModel):
    state: Literal[RunState.RUNNING.value, RunState.CANCELLED.value]
    lease_seconds: float


class MetricPointIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: Annotated[str, Field(min_length=1, max_length=100)]
    iteration: Annotated[int, Field(ge=0)]
    value: Annotated[float, Field(allow_inf_nan=True)]


class MetricBatch(LeaseBody):
    points: Annotated[list[MetricPointIn], Field(max_length=100_000)]


class MetricBatchRead(BaseModel):
    received: int
    stored: int


class ChunkRead(BaseModel):
    segment: int
    offset: int
    size: int
    sha256: str
    new: bool


class CheckpointStored(BaseModel):
    iteration: int
    sha256: str
    size: int
    new: bool


class LogTail(LeaseBody):
    text: Annotated[str, Field(max_length=1_000_000)]


class RunResult(LeaseBody):
    state: Literal[tuple(WORKER_ENDS)]
    result: dict | None = None
    error: Annotated[str | None, Field(max_length=100_000)] = None


class RunStateRead(BaseModel):
    run: int
    state: str


class PredictionsStored(BaseModel):
    sha256: str
    size: int
