"""Bodies of the worker-side API (server/api/routes/worker.py), separate Create / Read models."""
from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from crossview.wire import CheckpointRef, Claim, RunOutcome
from crossview.server.api.schemas.bounds import Count, Id, MAX_INT
from crossview.server.api.schemas.text import Storable
from crossview.server.api.schemas.names import MetricName, Name
from crossview.server.core.run_states import WORKER_ENDS, RunState

Text100 = Annotated[str, Field(max_length=100), Storable]


class WorkerRegister(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: Name
    host: Annotated[str, Field(max_length=255), Storable] = ""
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
    worker: Id


# The claim's shape is crossview/wire.py's, the one the worker parses the reply with; these two
# keep only their names (and the description) in the OpenAPI schema.
class CheckpointRefRead(CheckpointRef):
    pass


class ClaimRead(Claim):
    """A claimed run: what to train (spec, manifest) and where to resume (checkpoint)."""

    resume: CheckpointRefRead | None


class LeaseBody(BaseModel):
    """Who writes: the worker and the attempt it holds."""

    model_config = ConfigDict(extra="forbid")
    worker: Id
    attempt: Count


class HeartbeatRead(BaseModel):
    state: Literal[RunState.RUNNING.value, RunState.CANCELLED.value]
    lease_seconds: float


class MetricPointIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: MetricName
    iteration: Annotated[int, Field(ge=0, le=MAX_INT)]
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
    text: Annotated[str, Field(max_length=1_000_000), Storable]


class RunResult(LeaseBody):
    state: Literal[tuple(WORKER_ENDS)]
    # Typed (crossview/wire.py): a result the server could not read back is refused here with 422
    # naming the field, never stored (docs/security/results.md).
    result: RunOutcome | None = None
    error: Annotated[str | None, Field(max_length=100_000)] = None


class RunStateRead(BaseModel):
    run: int
    state: str


class PredictionsStored(BaseModel):
    sha256: str
    size: int
