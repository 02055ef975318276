"""The worker side of the API: register, claim, heartbeat, metric batches, recording chunks,
checkpoints, the log tail, release and result (docs/service.md, "Workers").

A worker token reaches these endpoints only (server/api/deps.py), and only as a worker it
registered: every run endpoint names the worker and the attempt it holds, and a write from a
worker that does not hold that attempt any more answers 409 naming why (lease taken over,
lapsed, run cancelled or finished).
"""
from __future__ import annotations

from contextlib import asynccontextmanager
from typing import Annotated, AsyncIterator

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response, status
from starlette.concurrency import run_in_threadpool

from crossview.server.api.deps import ServicesDep, WorkerDep
from crossview.server.core.domain import NotFound, TokenInfo
from crossview.server.services.live_proxy import live_url
from crossview.server.api.errors import ERRORS, ErrorRead
from crossview.server.api.middleware import DRAIN_BYTES
from crossview.server.api.schemas.bounds import ByteOffset, Count, Id, Iteration
from crossview.server.api.schemas.worker import (CheckpointRefRead, CheckpointStored, ChunkRead, ClaimRead, ClaimRequest,
                                   HeartbeatRead, LeaseBody, LogTail, MetricBatch, MetricBatchRead, PredictionsStored, RunResult,
                                   RunStateRead, WorkerRead, WorkerRegister)
from crossview.server.services.container import Services
from crossview.server.store.archives import ZipLimits
from crossview.server.store.blobs import BlobTooLarge, StagedBlob
from crossview.server.store.worker_runs import WorkerRunStore

# ERRORS first: a body that cannot be parsed answers 400 and a missing token 401 here too
# (found by schemathesis: POST /api/worker/runs/{run}/release with a non-JSON body).
router = APIRouter(prefix="/api/worker", tags=["worker"],
                   responses={**ERRORS,
                              403: {"model": ErrorRead, "description": "not a worker token, or a worker of another token"},
                              404: {"model": ErrorRead, "description": "no such worker or run"},
                              409: {"model": ErrorRead, "description": "the worker does not hold the run's attempt; "
                                                                       "detail says why"},
                              422: {"model": ErrorRead, "description": "bad field; detail names it"}})

MAX_CHUNK_BYTES = 256 * 1024 * 1024


def heartbeat_seconds(services: Services) -> float:
    """Three heartbeats per lease: one lost request never costs a lease."""
    return services.settings.lease_seconds / 3


def worker_store(services: ServicesDep) -> WorkerRunStore:
    return WorkerRunStore(services.db, services.blobs)


StoreDep = Annotated[WorkerRunStore, Depends(worker_store)]


def _own_worker(store: WorkerRunStore, token: TokenInfo, worker_id: int) -> None:
    """A worker token speaks only for the workers it registered; the anonymous principal of an open
    server (id 0) only for the workers registered without a token."""
    worker = store.worker(worker_id)
    if worker.token_id != (token.id or None):
        raise HTTPException(status.HTTP_403_FORBIDDEN, f"worker {worker_id} was registered with another token")


def _lease_refusal(store: WorkerRunStore, run: int, worker: int, attempt: int) -> HTTPException | None:
    """The answer to a worker that does not hold ``attempt`` of ``run`` (None: it does)."""
    try:
        why = store.lease_refusal(run, worker, attempt)
    except NotFound as exc:
        return HTTPException(status.HTTP_404_NOT_FOUND, exc.detail)
    return None if why is None else HTTPException(status.HTTP_409_CONFLICT, why)


async def _drain(request: Request) -> None:
    """Read a refused body and drop it (up to the middleware's budget), so the client gets the answer."""
    budget = DRAIN_BYTES
    async for block in request.stream():
        budget -= len(block)
        if budget <= 0:
            return


@asynccontextmanager
async def leased_body(request: Request, services: Services, store: WorkerRunStore, token: TokenInfo, run: int,
                      worker: int, attempt: int, media_type: str, limit: int) -> AsyncIterator[StagedBlob]:
    """A worker upload's body, spooled to a file in blobs/.tmp as it arrives (written, then renamed
    into place by the store, as every blob is), read only once the worker is known to hold the
    run's attempt: a refused upload is answered before its body is stored (docs/security/memory.md).
    The store checks the lease again in the transaction that records the blob."""
    try:
        await run_in_threadpool(_own_worker, store, token, worker)
        refusal = await run_in_threadpool(_lease_refusal, store, run, worker, attempt)
        if refusal is not None:
            raise refusal
    except HTTPException:
        await _drain(request)
        raise
    spool = services.blobs.spool(media_type, max_bytes=limit)
    try:
        async for block in request.stream():
            spool.write(block)
        staged = await run_in_threadpool(spool.finish)
    except BlobTooLarge:
        spool.abort()
        raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, f"body: larger than {limit} bytes") from None
    except BaseException:
        spool.abort()
        raise
    try:
        yield staged
    finally:
        staged.discard()


@router.post("/register", response_model=WorkerRead, status_code=status.HTTP_201_CREATED)
def register(body: WorkerRegister, services: ServicesDep, token: WorkerDep) -> WorkerRead:
    worker_id = services.runs.register_worker(body.name, body.host, body.device, body.torch_version,
                                              token_id=token.id or None)
    return WorkerRead(id=worker_id, name=body.name, host=body.host, device=body.device,
                      torch_version=body.torch_version, lease_seconds=services.settings.lease_seconds,
                      heartbeat_seconds=heartbeat_seconds(services))


@router.post("/claim", response_model=ClaimRead, responses={204: {"description": "no run is queued"}})
def claim(body: ClaimRequest, request: Request, services: ServicesDep, store: StoreDep, token: WorkerDep):
    """The oldest queued run, leased to the worker; 204 when the queue is empty."""
    _own_worker(store, token, body.worker)
    run = services.runs.claim(body.worker, services.settings.lease_seconds)
    if run is None:
        return Response(status_code=status.HTTP_204_NO_CONTENT)
    checkpoint = store.latest_checkpoint(run.id)
    resume = None if checkpoint is None else CheckpointRefRead(
        iteration=checkpoint.iteration, sha256=checkpoint.sha256, size=checkpoint.size,
        url=f"/api/blobs/{checkpoint.sha256}")
    return ClaimRead(run=run.id, attempt=run.attempt, recording_id=str(run.id), segment=run.attempt,
                     spec=run.spec, method=run.method, labeled_cameras=run.labeled_cameras,
                     manifest_hash=run.manifest_hash, manifest_url=f"/api/manifests/{run.manifest_hash}",
                     resume=resume, lease_expires_at=run.lease_expires_at,
                     lease_seconds=services.settings.lease_seconds, heartbeat_seconds=heartbeat_seconds(services),
                     live_url=live_url(services.settings, request.url.hostname))


@router.post("/runs/{run}/init", response_model=CheckpointRefRead)
def init_checkpoint(run: Id, body: LeaseBody, services: ServicesDep, store: StoreDep,
                    token: WorkerDep) -> CheckpointRefRead:
    """The checkpoint the held run starts from when its spec's ``init`` is ``run:ID``: that run's
    latest (its bytes at ``url``). 404 naming the field when the spec names no run, or the run
    named is gone or has no checkpoint (server/services/init_source.py)."""
    from crossview.server.services.init_source import resolve_init

    _own_worker(store, token, body.worker)
    refusal = _lease_refusal(store, run, body.worker, body.attempt)
    if refusal is not None:
        raise refusal
    checkpoint = resolve_init(run, services.runs, store)
    return CheckpointRefRead(iteration=checkpoint.iteration, sha256=checkpoint.sha256, size=checkpoint.size,
                             url=f"/api/blobs/{checkpoint.sha256}")


@router.post("/runs/{run}/heartbeat", response_model=HeartbeatRead)
def heartbeat(run: Id, body: LeaseBody, services: ServicesDep, store: StoreDep, token: WorkerDep) -> HeartbeatRead:
    """Renew the lease. ``state: cancelled`` tells the worker to stop (it then writes nothing more)."""
    _own_worker(store, token, body.worker)
    state = services.runs.heartbeat(run, body.worker, body.attempt, services.settings.lease_seconds)
    return HeartbeatRead(state=state, lease_seconds=services.settings.lease_seconds)


@router.post("/runs/{run}/metrics", response_model=MetricBatchRead)
def add_metrics(run: Id, body: MetricBatch, store: StoreDep, token: WorkerDep) -> MetricBatchRead:
    """A batch of points; a (name, iteration) already stored is kept as it was (a replay after resume)."""
    _own_worker(store, token, body.worker)
    stored = store.add_metrics(run, body.worker, body.attempt,
                               [(p.name, p.iteration, p.value) for p in body.points])
    return MetricBatchRead(received=len(body.points), stored=stored)


@router.put("/runs/{run}/recording/{segment}", response_model=ChunkRead,
            openapi_extra={"requestBody": {"content": {"application/octet-stream": {}}, "required": True}})
async def put_recording_chunk(run: Id, segment: Count, request: Request, services: ServicesDep, store: StoreDep,
                              token: WorkerDep, worker: Annotated[Id, Query()], attempt: Annotated[Count, Query()],
                              offset: Annotated[ByteOffset, Query()]) -> ChunkRead:
    """Bytes ``offset`` .. of the attempt's ``.rrd`` (segment = attempt). Re-sending a stored chunk is
    accepted; other bytes at a stored offset, or a gap, answer 409 with the segment's length."""
    async with leased_body(request, services, store, token, run, worker, attempt, "application/octet-stream",
                           MAX_CHUNK_BYTES) as data:
        chunk, new = await run_in_threadpool(store.add_chunk, run, worker, attempt, segment, offset, data)
    return ChunkRead(segment=chunk.segment, offset=chunk.offset, size=chunk.size, sha256=chunk.sha256, new=new)


@router.put("/runs/{run}/checkpoint", response_model=CheckpointStored,
            openapi_extra={"requestBody": {"content": {"application/octet-stream": {}}, "required": True}})
async def put_checkpoint(run: Id, request: Request, services: ServicesDep, store: StoreDep, token: WorkerDep,
                         worker: Annotated[Id, Query()], attempt: Annotated[Count, Query()],
                         iteration: Annotated[Iteration, Query()]) -> CheckpointStored:
    """A checkpoint file (crossview.train.checkpoint) after ``iteration``; the latest resumes the run."""
    async with leased_body(request, services, store, token, run, worker, attempt, "application/octet-stream",
                           services.settings.max_upload_bytes) as data:
        ref, new = await run_in_threadpool(store.add_checkpoint, run, worker, attempt, iteration, data)
    return CheckpointStored(iteration=ref.iteration, sha256=ref.sha256, size=ref.size, new=new)


@router.put("/runs/{run}/predictions", response_model=PredictionsStored,
            openapi_extra={"requestBody": {"content": {"application/zip": {}}, "required": True}})
async def put_predictions(run: Id, request: Request, services: ServicesDep, store: StoreDep, token: WorkerDep,
                          worker: Annotated[Id, Query()], attempt: Annotated[Count, Query()]) -> PredictionsStored:
    """The run's predicted masks (``crossview predict``'s folder as a zip); the result names its sha256."""
    async with leased_body(request, services, store, token, run, worker, attempt, "application/zip",
                           services.settings.max_upload_bytes) as data:
        sha = await run_in_threadpool(store.add_predictions, run, worker, attempt, data,
                                      limits=ZipLimits.of(services.settings))
    return PredictionsStored(sha256=sha, size=data.size)


@router.put("/runs/{run}/log", status_code=status.HTTP_204_NO_CONTENT)
def put_log(run: Id, body: LogTail, store: StoreDep, token: WorkerDep) -> Response:
    """The tail of the worker's log of this run (the server keeps the last 64 KiB)."""
    _own_worker(store, token, body.worker)
    store.set_log_tail(run, body.worker, body.attempt, body.text)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post("/runs/{run}/release", response_model=RunStateRead)
def release(run: Id, body: LeaseBody, store: StoreDep, token: WorkerDep) -> RunStateRead:
    """Give the run back to the queue now (a worker shutting down); it resumes from its last checkpoint."""
    _own_worker(store, token, body.worker)
    state = store.release(run, body.worker, body.attempt)
    return RunStateRead(run=run, state=state)


@router.post("/runs/{run}/result", response_model=RunStateRead)
def finish(run: Id, body: RunResult, services: ServicesDep, store: StoreDep, token: WorkerDep) -> RunStateRead:
    """The run's end: ``succeeded`` with its result, or ``failed`` with the traceback's tail."""
    _own_worker(store, token, body.worker)
    result = None if body.result is None else body.result.stored()
    record = services.runs.finish(run, body.worker, body.attempt, body.state, result=result, error=body.error)
    return RunStateRead(run=run, state=record.state)
