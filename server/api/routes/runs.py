"""Runs as users see them: list, read, cancel, retry; metrics, recording, checkpoint, log, predictions."""
from __future__ import annotations

import math
import zipfile
from typing import Annotated, Iterator, Literal

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response, status
from fastapi.responses import PlainTextResponse, StreamingResponse
from fastapi.security import HTTPAuthorizationCredentials

from crossview.names import frame_name
from crossview.server.api.deps import ServicesDep, UserDep, bearer_scheme, require_user
from crossview.server.core.domain import TokenInfo
from crossview.server.services.live_proxy import live_url
from crossview.server.services.recording_links import recording_link
from crossview.server.api.byte_ranges import RangedFileResponse
from crossview.server.api.errors import ERRORS, ErrorRead
from crossview.server.api.schemas.bounds import Count, Frame, Id
from crossview.server.api.schemas.names import Name
from crossview.server.api.schemas.runs import (MetricSeriesRead, MetricsRead, RunListedRead, RunPage, RunRead, RunState,
                                    RunStatesRead, SuggestionRead, SuggestionsRead, readable_result)
from crossview.server.core.run_states import LEASED
from crossview.server.core.run_states import RunState as _States
from crossview.wire import MAX_SUGGESTIONS

router = APIRouter(prefix="/api/runs", tags=["runs"], responses=ERRORS)
RunId = Id
SUCCEEDED = _States.SUCCEEDED.value
NOT_FOUND = {404: {"model": ErrorRead, "description": "no such run, or it has not produced this yet"}}
WRONG_STATE = {409: {"model": ErrorRead, "description": "the run is in a state this move does not start from"}}


def ranges(media_type: str) -> dict:
    """A stored file's answers to a Range header (server/api/byte_ranges.py), for the OpenAPI document."""
    return {206: {"content": {media_type: {}}, "description": "the range asked (HTTP Range)"},
            416: {"description": "the range starts past the end"}}


def _files(services):
    """What workers wrote about their runs (server/store/worker_runs.py)."""
    from crossview.server.store.worker_runs import WorkerRunStore

    return WorkerRunStore(services.db, services.blobs)


@router.get("", response_model=RunPage)
def list_runs(services: ServicesDep, _: UserDep,
              comparison: Id | None = None,
              rig: Annotated[Id | None, Query(description="only runs of this rig")] = None,
              state: Annotated[RunState | None, Query(description="only runs in this state")] = None,
              cursor: Annotated[Count | None, Query(description="next_cursor of the previous "
                                                  "page")] = None,
              limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> RunPage:
    """Runs in id order, a page at a time, each with its last loss, iteration and evaluation IoU and
    its worker's name (what a live runs table shows, without a request per run)."""
    from crossview.server.store.run_listing import run_summaries

    page = run_summaries(services.db, comparison_id=comparison, rig_id=rig, state=state, after=cursor, limit=limit + 1)
    more = len(page) > limit
    page = page[:limit]
    cap = services.settings.max_attempts
    return RunPage(runs=[RunListedRead.of_summary(r, max_attempts=cap) for r in page],
                   next_cursor=page[-1].id if more else None)


@router.get("/states", response_model=RunStatesRead)
def run_states(_: UserDep) -> RunStatesRead:
    """A run's states, which are final, and the moves between them (server/core/run_states.py)."""
    return RunStatesRead.of_module()


@router.get("/{run}", response_model=RunRead, responses=NOT_FOUND)
def read_run(run: RunId, request: Request, services: ServicesDep, _: UserDep) -> RunRead:
    read = RunRead.of(services.runs.get(run), max_attempts=services.settings.max_attempts)
    if read.state == LEASED:  # its worker tees to the proxy (serve --live) only while it runs
        read.live_url = live_url(services.settings, request.url.hostname)
    read.recording_url = recording_link(services.settings.data_dir, run, services.settings.recording_link_seconds)
    return read


@router.post("/{run}/cancel", response_model=RunRead, responses={**NOT_FOUND, **WRONG_STATE})
def cancel_run(run: RunId, services: ServicesDep, _: UserDep) -> RunRead:
    """queued or running -> cancelled; a running worker stops at its next heartbeat."""
    return RunRead.of(services.runs.cancel(run), max_attempts=services.settings.max_attempts)


@router.post("/{run}/retry", response_model=RunRead, responses={**NOT_FOUND, **WRONG_STATE})
def retry_run(run: RunId, services: ServicesDep, _: UserDep) -> RunRead:
    """failed or cancelled -> queued (resumes from its last checkpoint when it has one)."""
    return RunRead.of(services.runs.retry(run), max_attempts=services.settings.max_attempts)


@router.get("/{run}/metrics", response_model=MetricsRead, responses=NOT_FOUND)
def run_metrics(run: RunId, request: Request, services: ServicesDep, _: UserDep,
                names: Annotated[list[str] | None, Query(description="metric names (repeat, or comma "
                                                         "separated); default all")] = None,
                max_points: Annotated[int, Query(ge=1, le=100_000, description="buckets per series at most; "
                                                 "each keeps its min, max and last value")] = 1000) -> MetricsRead:
    wanted = metric_names(names)
    services.runs.get(run)
    series = request.app.state.metric_cache.series(services.db, run, wanted, max_points)
    body = MetricsRead.model_construct(run=run, max_points=max_points, series=series_read(series))
    # Built from typed arrays, so validating 4 x 1,000 numbers per series again would only cost time
    # (a plot polls this); the response model still documents the shape.
    return Response(body.model_dump_json(), media_type="application/json")


def _finite(values: list[float]) -> list[float | None]:
    """finite() of a list of floats, the common all-finite case checked in C (a comparison's page
    sends 200 runs x 2 series x 3 lists: finite()'s call per number took half the answer's time)."""
    from crossview.server.api.schemas.runs import finite

    return values if all(map(math.isfinite, values)) else finite(values)


def series_read(series) -> list[MetricSeriesRead]:
    """Series of server/store/metrics.py as response bodies, unvalidated (see run_metrics)."""
    return [MetricSeriesRead.model_construct(name=s.name, count=s.count, downsampled=s.downsampled,
                                             iteration=s.iteration, value=_finite(s.value), min=_finite(s.min),
                                             max=_finite(s.max)) for s in series]


def metric_names(names: list[str] | None) -> list[str] | None:
    """?names=a,b&names=c -> [a, b, c]; none -> None (all). A name that is not a metric name
    (crossview/names.py) names no stored series: 422 ``names: ...`` (before it reaches a query,
    where a NUL character failed on Postgres)."""
    from crossview.names import metric_name_error

    wanted = [n for item in names or [] for n in item.split(",") if n]
    for name in wanted:
        error = metric_name_error(name)
        if error is not None:
            raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, f"names: {error}")
    return wanted or None


# Who reads a recording through a signed link (recording_url): that link's holder, for that run only.
RECORDING_LINK = TokenInfo(id=-1, name="recording link", role="link", created_at=None)  # type: ignore[arg-type]


def recording_reader(run: RunId, services: ServicesDep,
                     credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)],
                     exp: Annotated[str | None, Query(description="with sig: a signed link's expiry (recording_url "
                                                      "of GET /api/runs/{run})")] = None,
                     sig: Annotated[str | None, Query(description="with exp: a signed link's signature")] = None,
                     token: Annotated[str | None, Query(description="not accepted (401): a token in a URL reaches "
                                                        "logs; use recording_url")] = None) -> TokenInfo:
    """A bearer token, or a signed link (what the viewer and ``rerun <url>`` send: no header)."""
    from crossview.server.api.deps import current_token
    from crossview.server.services.recording_links import verify

    if token is not None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "?token= is not accepted (a token in a URL reaches logs "
                            "and histories): send Authorization: Bearer, or use the run's recording_url, a signed "
                            f"link (GET /api/runs/{run})")
    if exp is not None or sig is not None:
        if not verify(services.settings.data_dir, run, exp, sig):
            raise HTTPException(status.HTTP_401_UNAUTHORIZED, f"recording link: invalid or expired signature "
                                f"(GET /api/runs/{run} gives a fresh recording_url)")
        return RECORDING_LINK
    return require_user(current_token(services, credentials))


Segment = Annotated[Count | None, Query(description="one attempt's segment alone (a "
                                      "complete .rrd with its own footer); default all, concatenated")]
RECORDING_ANSWERS = {200: {"content": {"application/octet-stream": {}}, "description": "the whole .rrd"},
                     206: {"content": {"application/octet-stream": {}}, "description": "the range asked"},
                     304: {"description": "unchanged since the ETag given in If-None-Match"},
                     416: {"description": "the range starts past the end"}, **NOT_FOUND}


@router.get("/{run}/recording.rrd", response_class=Response, responses=RECORDING_ANSWERS)
def run_recording(run: RunId, request: Request, services: ServicesDep,
                  _: Annotated[TokenInfo, Depends(recording_reader)], segment: Segment = None) -> Response:
    """The run's rerun recording, everything uploaded so far (valid while the run goes). HTTP Range,
    ETag; CORS for GET from rerun's web viewer (``CROSSVIEW_RECORDING_CORS_ORIGINS``)."""
    return _recording(run, request, services, segment)


@router.head("/{run}/recording.rrd", response_class=Response, responses=RECORDING_ANSWERS)
def run_recording_head(run: RunId, request: Request, services: ServicesDep,
                       _: Annotated[TokenInfo, Depends(recording_reader)], segment: Segment = None) -> Response:
    """The headers of GET: size (Content-Length), ETag, Accept-Ranges."""
    return _recording(run, request, services, segment)


def _recording(run: int, request: Request, services, segment: int | None) -> Response:
    from crossview.server.api.byte_ranges import RangeNotSatisfiable, parse_range
    from crossview.server.services.recordings import served

    chunks = _files(services).chunks(run)
    if segment is not None:
        chunks = [c for c in chunks if c.segment == segment]
    # Served from the chunks as they are; only what never grows again is written (server/services/recordings.py).
    recording = served(services.blobs, services.settings.data_dir / "recordings", run, chunks)
    if recording is None:
        which = f"segment {segment} of its recording" if segment is not None else "recording"
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"run {run} has no {which} yet")
    total, tag = recording.size, f'"{recording.etag}"'
    headers = {"ETag": tag, "Accept-Ranges": "bytes", "Cache-Control": "no-cache",
               "Content-Disposition": f'inline; filename="run-{run}.rrd"'}
    if tag in [t.strip() for t in request.headers.get("if-none-match", "").split(",")]:
        return Response(status_code=status.HTTP_304_NOT_MODIFIED, headers=headers)
    wanted = request.headers.get("range")
    if_range = request.headers.get("if-range")
    if if_range is not None and if_range.strip() != tag:
        wanted = None  # the client's copy is of another version: send it all
    try:
        span = parse_range(wanted, total)
    except RangeNotSatisfiable:
        return Response(status_code=status.HTTP_416_RANGE_NOT_SATISFIABLE,
                        headers={**headers, "Content-Range": f"bytes */{total}"})
    start, end = span if span is not None else (0, total - 1)
    headers["Content-Length"] = str(end - start + 1)
    code = status.HTTP_200_OK
    if span is not None:
        code = status.HTTP_206_PARTIAL_CONTENT
        headers["Content-Range"] = f"bytes {start}-{end}/{total}"
    if request.method == "HEAD":
        return Response(status_code=code, headers=headers, media_type="application/octet-stream")
    return StreamingResponse(recording.read(start, end), status_code=code, headers=headers,
                             media_type="application/octet-stream")


@router.get("/{run}/checkpoint", response_class=Response,
            responses={200: {"content": {"application/octet-stream": {}}, "description": "the latest checkpoint "
                             "(torch.load-able dict; X-Checkpoint-Iteration names its iteration)"},
                       **ranges("application/octet-stream"),
                       **NOT_FOUND})
def run_checkpoint(run: RunId, services: ServicesDep, _: UserDep) -> Response:
    services.runs.get(run)
    latest = _files(services).latest_checkpoint(run)
    if latest is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"run {run} has no checkpoint yet")
    return RangedFileResponse(services.blobs.path(latest.sha256), media_type="application/octet-stream",
                        filename=f"run-{run}-checkpoint-{latest.iteration}.pt",
                        headers={"ETag": f'"{latest.sha256}"', "X-Checkpoint-Iteration": str(latest.iteration)})


@router.get("/{run}/log", response_class=Response,
            responses={200: {"content": {"text/plain": {}}, "description": "the tail of the run's log"},
                       **NOT_FOUND})
def run_log(run: RunId, services: ServicesDep, _: UserDep) -> Response:
    return PlainTextResponse(_files(services).log_tail(run))


@router.get("/{run}/suggestions", response_model=SuggestionsRead,
            responses={404: {"model": ErrorRead, "description": "no such run, or its worker ranked no views"},
                       409: {"model": ErrorRead, "description": "the run has not succeeded"}})
def run_suggestions(run: RunId, services: ServicesDep, _: UserDep,
                    count: Annotated[int, Query(ge=1, le=MAX_SUGGESTIONS, description="how many views, best first")]
                    = 10) -> SuggestionsRead:
    """The views of the run's rig to label next, best first, each with its score and reason
    (docs/suggest.md). Ranked by the worker from the final checkpoint when the run succeeded (the
    server loads no model), so this is one read."""
    record = services.runs.get(run)
    if record.state != SUCCEEDED:
        raise HTTPException(status.HTTP_409_CONFLICT, f"run {run} is {record.state}: suggestions come from a "
                                                      "succeeded run's final model")
    stored = (readable_result(record.result)[0] or {}).get("suggestions")
    if not stored:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"run {run} has no suggestions (its worker ranked none: a run "
                                                       "trained before suggestions existed, or without a checkpoint; "
                                                       "`crossview suggest` ranks a pulled run folder offline)")
    manifest = services.rigs.manifest_by_hash(record.manifest_hash)
    out = []
    for item in stored[:count]:
        image = manifest.image(item["camera"], item["frame"])
        out.append(SuggestionRead(**item, image_url=f"/api/blobs/{image.sha256}" if image else None,
                                  thumbnail_url=f"/api/blobs/{image.thumbnail_sha256}" if image else None))
    return SuggestionsRead(run=run, comparison_id=record.comparison_id, rig_id=record.rig_id,
                           manifest_hash=record.manifest_hash, labeled_cameras=list(record.labeled_cameras),
                           count=len(out), suggestions=out)


def _predictions_sha(services, run: int) -> str:
    """The sha256 of the run's predictions zip (named by its result, never a path), or a 404."""
    from crossview.server.store.predictions import predictions_blob

    record = services.runs.get(run)
    sha = predictions_blob(readable_result(record.result)[0])
    if not sha or not services.blobs.exists(sha):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"run {run} has no predictions (state {record.state}; a "
                                                       "worker uploads them when the run succeeds)")
    return sha


PREDICTION_FORMATS = Literal["zip", "png", "coco", "coco-rle", "coco-polygons", "cvat", "labelstudio"]
PREDICTION_TYPES = {"coco-rle": ("application/json", "coco-rle.json"), "coco-polygons": ("application/json",
                                                                                          "coco-polygons.json"),
                    "cvat": ("application/xml", "cvat.xml"), "labelstudio": ("application/json", "labelstudio.json")}


@router.get("/{run}/predictions", response_class=Response,
            responses={200: {"content": {"application/zip": {}, "application/json": {}, "application/xml": {}},
                             "description": "zip (or png, the same): masks/<camera>/<frame>.png (0/255) and "
                                            "predictions.json; coco: that COCO JSON alone (compressed RLE, as the "
                                            "worker wrote it); coco-rle, coco-polygons: COCO for a labeling tool; "
                                            "cvat: CVAT for images 1.1 XML; labelstudio: Label Studio tasks with "
                                            "brush pre-annotations (docs/labeling.md)"},
                       **ranges("application/zip"), **NOT_FOUND})
def run_predictions(run: RunId, services: ServicesDep, _: UserDep,
                    format: Annotated[PREDICTION_FORMATS, Query(
                        description="zip / png of PNG masks, coco (the worker's COCO RLE), or a labeling tool's "
                                    "file")] = "zip",
                    category: Annotated[str, Query(
                        min_length=1, max_length=200,
                        description="the label's name in the tool (coco-rle, coco-polygons, cvat, labelstudio)")
                    ] = "subject",
                    name_pattern: Annotated[str, Query(min_length=1, max_length=200, description="each view's image "
                                                       "name in the tool: {camera} and {frame} (six digits) or "
                                                       "{frame:04d}")] = "{camera}/{frame}.png",
                    image_root: Annotated[str, Query(max_length=1000, description="labelstudio: put before each "
                                                     "name in data.image")] = "") -> Response:
    """Masks for every frame x camera, predicted by the run's final model (the worker uploads them
    when the run succeeds), as they are stored or in a labeling tool's format."""
    from crossview.server.services.prediction_exports import checked_options, export_predictions

    checked_options(category, name_pattern, image_root)  # a bad option is 422 before the run is looked at
    sha = _predictions_sha(services, run)
    if format in ("zip", "png"):
        return RangedFileResponse(services.blobs.path(sha), media_type="application/zip",
                            filename=f"run-{run}-predictions.zip", headers={"ETag": f'"{sha}"'})
    if format in PREDICTION_TYPES:
        media_type, suffix = PREDICTION_TYPES[format]
        # A rig of several classes: its predictions are class maps, one category per class.
        classes = services.rigs.manifest_by_hash(services.runs.get(run).manifest_hash).classes
        data = export_predictions(services.blobs.path(sha), format, max_pixels=services.settings.max_image_pixels,
                                  category=category, name_pattern=name_pattern, image_root=image_root, run=run,
                                  classes=classes)
        return Response(data, media_type=media_type,
                        headers={"Content-Disposition": f'attachment; filename="run-{run}-predictions-{suffix}"'})
    archive = zipfile.ZipFile(services.blobs.path(sha))
    try:
        entry = archive.open("predictions.json")
    except KeyError:
        archive.close()
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"run {run}'s predictions hold no predictions.json") from None
    return StreamingResponse(_streamed(archive, entry), media_type="application/json",
                             headers={"ETag": f'"{sha}-coco"'})


@router.get("/{run}/predictions/{camera}/{frame}.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}, "description": "the run's predicted mask of one view "
                                                                        "(0/255, the image's size)"},
                       **NOT_FOUND})
def run_prediction_view(run: RunId, camera: Name, frame: Frame, services: ServicesDep, _: UserDep) -> Response:
    """One view's predicted mask out of the run's predictions zip, streamed from its entry (the mask
    editor starts from it: web/static/js/editor/), so a page never fetches every view's mask."""
    sha = _predictions_sha(services, run)
    archive = zipfile.ZipFile(services.blobs.path(sha))
    try:
        entry = archive.open(f"masks/{camera}/{frame_name(frame)}.png")
    except KeyError:
        archive.close()
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"camera, frame: run {run}'s predictions hold no mask of "
                                                       f"camera {camera!r} at frame {frame}") from None
    return StreamingResponse(_streamed(archive, entry), media_type="image/png",
                             headers={"ETag": f'"{sha}-{camera}-{frame}"'})


def _streamed(archive: zipfile.ZipFile, entry) -> Iterator[bytes]:
    """A zip entry in blocks as it inflates, never whole in memory (docs/security/memory.md)."""
    try:
        yield from iter(lambda: entry.read(1 << 20), b"")
    finally:
        entry.close()
        archive.close()
