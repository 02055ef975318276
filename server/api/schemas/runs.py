"""Request and response bodies of comparisons and runs (Create / Read, FastAPI template style)."""
from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from crossview.wire import RunOutcome
from crossview.server.api.schemas.bounds import RigKey
from crossview.server.api.schemas.text import Storable
from crossview.server.core.domain import RunRecord
from crossview.server.core.run_states import FINAL, INITIAL, LEASED, STATES, TRANSITIONS

Method = Literal["no_aug", "prior", "cross"]
RunState = Literal[STATES]  # server/core/run_states.py: the OpenAPI document's enum of a run's states
CameraName = Annotated[str, Field(min_length=1, max_length=100), Storable]


def finite(value: Any) -> Any:
    """JSON has no NaN or infinity: a diverged loss or an empty view's IoU goes out as null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return value


UNREADABLE = "the stored result is unreadable: "


def readable_result(stored: Any) -> tuple[dict | None, str | None]:
    """A stored result as the API serves it, and None; or None and why it cannot be read.

    Results are typed when a worker sends them (crossview/wire.py ``RunOutcome``), but a row
    stored by an older server may hold anything; such a row is served with ``result: null`` and
    ``result_error`` naming the first bad fields, so no listing, run, comparison or Table 1 fails
    on it (docs/security/results.md). Non-finite floats of old rows go out as null, as before."""
    if stored is None:
        return None, None
    shown = finite(stored)
    try:
        RunOutcome.model_validate(shown)
    except ValidationError as exc:
        problems = [(".".join(map(str, e["loc"])) + ": " if e["loc"] else "") + e["msg"] for e in exc.errors()]
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        return None, UNREADABLE + "; ".join(problems[:3]) + more
    return shown, None


def _scores(run) -> tuple[dict, str | None]:
    """The run's overall scores (empty when none or unreadable) and why its result is unreadable."""
    result, error = readable_result(run.result)
    return (result or {}).get("metrics") or {}, error


class CellCreate(BaseModel):
    """One cell given explicitly: a method and its labeled cameras."""

    model_config = ConfigDict(extra="forbid")
    method: Method
    labeled_cameras: Annotated[list[CameraName], Field(min_length=1, max_length=1000)]


class ComparisonCreate(BaseModel):
    """A base spec plus either ``methods`` x ``labeled`` counts (labels drawn as ``crossview compare``
    draws them, from ``label_pool``) or explicit ``cells``."""

    model_config = ConfigDict(extra="forbid")
    rig: Annotated[RigKey, Field(description="rig id or name; its latest manifest")]
    name: Annotated[str, Field(max_length=255), Storable] = ""
    base_spec: dict[str, Any] = Field(default_factory=dict, description="ExperimentSpec fields (docs/spec.md) "
                                      "shared by every cell; not name, rig, method or the labels")
    methods: Annotated[list[Method] | None, Field(min_length=1, max_length=3)] = None
    labeled: Annotated[list[Annotated[int, Field(ge=1, le=10_000)]] | None, Field(min_length=1, max_length=100)] = None
    label_pool: Literal["half", "all"] | Annotated[list[CameraName], Field(min_length=1, max_length=10_000)] = "half"
    cells: Annotated[list[CellCreate] | None, Field(min_length=1, max_length=300)] = None

    @model_validator(mode="after")
    def _one_way_to_say_the_grid(self) -> "ComparisonCreate":
        if (self.labeled is None) == (self.cells is None):
            raise ValueError("give exactly one of 'labeled' (counts, with 'methods') and 'cells'")
        if self.cells is not None and self.methods is not None:
            raise ValueError("'methods' goes with 'labeled'; explicit 'cells' carry their own method")
        for field in ("methods", "labeled"):
            values = getattr(self, field)
            if values is not None and len(set(values)) != len(values):
                raise ValueError(f"'{field}' lists a value twice")
        return self


class ComparisonRelaunch(BaseModel):
    """The same comparison again on its rig's latest manifest, with more labeled cameras
    (docs/suggest.md "Label, then launch")."""

    model_config = ConfigDict(extra="forbid")
    add_labeled: Annotated[list[CameraName] | None, Field(min_length=1, max_length=1000, description="cameras "
                           "to add to every run's labeled ones; default: the cameras whose masks were added "
                           "or changed since the comparison's manifest")] = None
    name: Annotated[str, Field(max_length=255), Storable] = ""


class RunSummaryRead(BaseModel):
    id: int
    comparison_id: int | None
    rig_id: int
    manifest_hash: str
    method: str
    labeled: int
    labeled_cameras: list[str]
    state: RunState
    attempt: int
    created_at: datetime
    updated_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    iou: float | None = None
    pixel_acc: float | None = None
    result_error: str | None = Field(None, description="why the stored result cannot be read (a row of an older "
                                     "server); the result then shows as null")
    lost_attempts: int = Field(description="attempts whose worker was lost (the lease lapsed) since the run was "
                               "queued or retried")
    max_attempts: int = Field(description="the server's CROSSVIEW_MAX_ATTEMPTS: at this many lost attempts the "
                              "run fails instead of going back to the queue")

    @classmethod
    def of(cls, run: RunRecord, *, max_attempts: int) -> "RunSummaryRead":
        overall, error = _scores(run)
        return cls(id=run.id, comparison_id=run.comparison_id, rig_id=run.rig_id, manifest_hash=run.manifest_hash,
                   method=run.method, labeled=len(run.labeled_cameras), labeled_cameras=run.labeled_cameras,
                   state=run.state, attempt=run.attempt, created_at=run.created_at, updated_at=run.updated_at,
                   started_at=run.started_at, finished_at=run.finished_at, iou=overall.get("iou"),
                   pixel_acc=overall.get("pixel_acc"), result_error=error, lost_attempts=run.lost_attempts,
                   max_attempts=max_attempts)


class RunListedRead(RunSummaryRead):
    """A run in a listing, with what a live runs table shows: its last loss/total point (iteration
    and value), its last evaluation IoU (metric/iou, while it trains; ``iou`` is the final one) and
    the name of the worker of its current attempt."""

    iteration: int | None = Field(None, description="iteration of the last loss/total point; null before it")
    loss: float | None = Field(None, description="the last loss/total value")
    eval_iou: float | None = Field(None, description="the last metric/iou value (the evaluation views)")
    worker: str | None = Field(None, description="name of the worker that took the current attempt")

    @classmethod
    def of_summary(cls, run, *, max_attempts: int) -> "RunListedRead":
        """From a :class:`crossview.server.store.run_listing.RunSummary`."""
        overall, error = _scores(run)
        return cls(id=run.id, comparison_id=run.comparison_id, rig_id=run.rig_id, manifest_hash=run.manifest_hash,
                   method=run.method, labeled=len(run.labeled_cameras), labeled_cameras=run.labeled_cameras,
                   state=run.state, attempt=run.attempt, created_at=run.created_at, updated_at=run.updated_at,
                   started_at=run.started_at, finished_at=run.finished_at, iou=overall.get("iou"),
                   pixel_acc=overall.get("pixel_acc"), result_error=error, lost_attempts=run.lost_attempts,
                   max_attempts=max_attempts, iteration=run.iteration,
                   loss=finite(run.loss), eval_iou=finite(run.eval_iou), worker=run.worker)


class RunRead(RunSummaryRead):
    """A run in full: its spec, lease, error and result (the worker's summary: metrics, per_camera, ...)."""

    manifest_id: int
    spec: dict[str, Any]
    lease_owner: int | None
    lease_expires_at: datetime | None
    error: str | None
    result: dict[str, Any] | None = Field(description="the worker's summary (crossview/wire.py RunOutcome); null "
                                          "before it ends, or when result_error says it cannot be read")
    live_url: str | None = Field(default=None, description="while the run is running on a server started with "
                                 "--live: the rerun gRPC proxy its worker streams to (open it in a rerun viewer)")
    recording_url: str | None = Field(default=None, description="on GET /api/runs/{run}: its recording as a "
                                      "short-lived signed link (CROSSVIEW_RECORDING_LINK_SECONDS), opened without a "
                                      "token header (the web viewer, `rerun <url>`)")

    @classmethod
    def of(cls, run: RunRecord, *, max_attempts: int) -> "RunRead":
        return cls(**RunSummaryRead.of(run, max_attempts=max_attempts).model_dump(), manifest_id=run.manifest_id,
                   spec=finite(run.spec), lease_owner=run.lease_owner, lease_expires_at=run.lease_expires_at,
                   error=run.error, result=readable_result(run.result)[0])


class RunPage(BaseModel):
    runs: list[RunListedRead]
    next_cursor: int | None = Field(description="pass as ?cursor= for the next page; null on the last page")


class ComparisonRead(BaseModel):
    id: int
    name: str
    rig_id: int
    manifest_version: int
    manifest_hash: str
    base_spec: dict[str, Any]
    methods: list[str]
    labeled: list[int]
    created_at: datetime
    states: dict[str, int] = Field(description="how many runs are in each state")
    finished: bool = Field(description="every run succeeded, failed or was cancelled")
    runs: list[RunSummaryRead]

    @classmethod
    def of(cls, c, *, max_attempts: int) -> "ComparisonRead":
        states: dict[str, int] = {}
        for r in c.runs:
            states[r.state] = states.get(r.state, 0) + 1
        return cls(id=c.id, name=c.name, rig_id=c.rig_id, manifest_version=c.manifest_version,
                   manifest_hash=c.manifest_hash, base_spec=finite(c.base_spec), methods=c.methods,
                   labeled=c.labeled, created_at=c.created_at, states=states,
                   finished=all(r.state in FINAL for r in c.runs),
                   runs=[RunSummaryRead.of(r, max_attempts=max_attempts) for r in c.runs])


class TransitionRead(BaseModel):
    name: str
    sources: list[RunState] = Field(description="the states it moves from")
    target: RunState = Field(description="the state it moves to")
    by: Literal["worker", "user", "server"] = Field(description="who makes it (server: the lease sweeper)")
    lease: bool = Field(description="only the worker holding the run's current attempt may make it")


class RunStatesRead(BaseModel):
    """A run's states and moves as server/core/run_states.py defines them (the web pages read them
    here rather than spelling them)."""

    states: list[RunState]
    initial: RunState = Field(description="a new run's state")
    leased: RunState = Field(description="the state in which a worker holds the run")
    final: list[RunState] = Field(description="the states a run stays in until a user moves it")
    transitions: list[TransitionRead]

    @classmethod
    def of_module(cls) -> "RunStatesRead":
        return cls(states=list(STATES), initial=INITIAL, leased=LEASED, final=list(FINAL),
                   transitions=[TransitionRead(name=t.name, sources=t.from_states, target=t.target.value, by=t.by,
                                               lease=t.lease) for t in TRANSITIONS.values()])


class ComparisonPage(BaseModel):
    comparisons: list[ComparisonRead]
    next_cursor: int | None


class CameraScores(BaseModel):
    iou: float | None = None
    pixel_acc: float | None = None
    iou_full: float | None = None
    pixel_acc_full: float | None = None
    views: int | None = None


class ResultCell(CameraScores):
    method: str
    labeled: int
    labeled_cameras: list[str]
    run: int
    state: RunState
    per_camera: dict[str, CameraScores]
    result_error: str | None = Field(None, description="why the run's stored result cannot be read; its scores "
                                     "are then null")


class ResultRow(BaseModel):
    method: str
    iou: list[float | None] = Field(description="per labeled count, in the order of 'labeled'")
    pixel_acc: list[float | None]


class ResultsRead(BaseModel):
    """The paper's Table 1: methods down, labeled-view counts across, IoU and pixel accuracy; cells of
    runs that have not succeeded are null."""

    comparison: int
    methods: list[str]
    labeled: list[int]
    complete: bool = Field(description="every cell has succeeded")
    rows: list[ResultRow]
    cells: list[ResultCell]
    table: str = Field(description="the table as `crossview compare` prints it")


class MetricSeriesRead(BaseModel):
    name: str
    count: int = Field(description="points stored")
    downsampled: bool
    iteration: list[int] = Field(description="each bucket's last iteration")
    value: list[float | None] = Field(description="each bucket's last value")
    min: list[float | None]
    max: list[float | None]


class MetricsRead(BaseModel):
    run: int
    max_points: int
    series: list[MetricSeriesRead]


class ComparisonMetricsRead(BaseModel):
    """The series of many runs of one comparison in one answer (a runs page draws them all)."""

    comparison: int
    max_points: int
    runs: list[MetricsRead] = Field(description="every run asked for, in id order; a run without points has no "
                                    "series")


class SuggestionRead(BaseModel):
    """A view to label next (docs/suggest.md), with its image in the run's manifest."""

    frame: int
    camera: str
    score: float = Field(description="0.5 gain + 0.5 spread, in [0, 1] (docs/suggest.md)")
    reason: str
    excess: float = Field(description="share of the prediction outside the labeled views' hull")
    loose: float = Field(description="share of the hull the prediction leaves out")
    unsure: float = Field(description="mean 4 P (1 - P) where the subject can be")
    nearest_degrees: float = Field(description="angle to the nearest labeled or earlier-suggested camera")
    image_url: str | None = Field(description="the view's image in the run's manifest (null if it has none)")
    thumbnail_url: str | None


class SuggestionsRead(BaseModel):
    run: int
    comparison_id: int | None
    rig_id: int
    manifest_hash: str
    labeled_cameras: list[str]
    count: int = Field(description="how many suggestions follow (at most the count asked)")
    suggestions: list[SuggestionRead]
