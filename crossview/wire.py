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
from typing import Annotated

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from crossview.names import checked_metric_name, checked_name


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


# ------------------------------------------------------------------------------ a run's result
# What a worker sends as a succeeded (or failed) run's ``result`` and the server stores and serves
# (issue 20, point 4; docs/security/results.md). Unlike the replies above, this shape is closed:
# known keys only (``extra="forbid"``) and strict types (no "0.5" for 0.5, no 1 for true), every
# number finite and bounded, hashes as sha256 hex, camera and metric names by the names rule
# (crossview/names.py), lists and maps bounded. The server answers 422 naming the field on
# anything else, and reads stored rows through the same model, so one row it cannot read
# shows as unreadable instead of failing a listing. Every key may be left out (a result of
# ``{}`` is one); the worker sends non-finite floats (a diverged loss) as null.
MAX_CAMERAS = 1000
MAX_LOSS_TERMS = 100
MAX_COUNT = 2**63 - 1  # the store's integer columns
MAX_SECONDS = 10.0**9  # about 30 years

Finite = Annotated[float, Field(allow_inf_nan=False)]
Score = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
Seconds = Annotated[float, Field(ge=0.0, le=MAX_SECONDS, allow_inf_nan=False)]
Count = Annotated[int, Field(ge=0, le=MAX_COUNT)]
Sha256 = Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]


_name, _metric_name = checked_name, checked_metric_name  # crossview.names: one validator each


CameraName = Annotated[str, AfterValidator(_name)]
MetricName = Annotated[str, AfterValidator(_metric_name)]


class Scores(BaseModel):
    """Scores of evaluation views (crossview/train/evaluate.py): overall, or of one camera."""

    model_config = ConfigDict(extra="forbid", strict=True)
    iou: Score | None = None
    pixel_acc: Score | None = None
    iou_full: Score | None = None
    pixel_acc_full: Score | None = None
    views: Count | None = None


MAX_SUGGESTIONS = 100  # crossview.suggest.MAX_COUNT: the most a run keeps (and the API's bound on count)
Frame = Annotated[int, Field(ge=0, le=2**31 - 1)]


class SuggestedView(BaseModel):
    """One view to label next (crossview/suggest.py, docs/suggest.md): its score, the terms it is
    made of, and the reason in words."""

    model_config = ConfigDict(extra="forbid", strict=True)
    frame: Frame
    camera: CameraName
    score: Score
    reason: Annotated[str, Field(max_length=500)]
    excess: Score
    loose: Score
    unsure: Score
    nearest_degrees: Annotated[float, Field(ge=0.0, le=180.0, allow_inf_nan=False)]


class RunOutcome(BaseModel):
    """A run's ``result``: what worker/training.py's ``run_summary`` sends."""

    model_config = ConfigDict(extra="forbid", strict=True)
    run_id: Count | None = None
    method: CameraName | None = None  # a name (the spec's method: no_aug, prior, cross)
    labeled_cameras: Annotated[list[CameraName], Field(max_length=MAX_CAMERAS)] | None = None
    iterations: Count | None = None
    cancelled: bool | None = None
    metrics: Scores | None = None
    per_camera: Annotated[dict[CameraName, Scores], Field(max_length=MAX_CAMERAS)] | None = None
    seconds_per_iteration: Seconds | None = None
    transfer_forward_share: Score | None = None
    wall_seconds: Seconds | None = None
    # The last iteration's loss terms by metric name ("loss/total", "lr", and "iteration" itself).
    final_losses: Annotated[dict[MetricName, Finite | None], Field(max_length=MAX_LOSS_TERMS)] | None = None
    attempt: Count | None = None
    fetch_seconds: Seconds | None = None
    finish_seconds: Seconds | None = None
    server_write_seconds: Seconds | None = None
    upload_wait_seconds: Seconds | None = None
    predictions_sha256: Sha256 | None = None  # the run's predictions zip (PUT .../predictions)
    # The views to label next, best first (docs/suggest.md "Where it runs"): the worker ranks them
    # from the final checkpoint, where the model is; the server only reads them.
    suggestions: Annotated[list[SuggestedView], Field(max_length=MAX_SUGGESTIONS)] | None = None

    def stored(self) -> dict:
        """The result as the store keeps it: the keys that were given, as given."""
        return self.model_dump(mode="json", exclude_unset=True)
