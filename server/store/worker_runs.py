"""What a worker writes about the run it holds: metrics, recording chunks, checkpoints, the log
tail, its release. Every write checks the lease in its own transaction, through the store's one
guard (``move_run`` of server/store/runs.py with ``HOLD``: the lease rule of
server/core/run_states.py), so a worker whose lease was taken over, lapsed or cancelled changes
nothing, and the Conflict it gets names why.

Recording chunks: a run's ``.rrd`` is written by one attempt after another. Each attempt's file
is a *segment* (segment number = attempt), uploaded in chunks at byte offsets; a chunk re-sent
at an offset already stored with the same bytes is accepted (idempotent), one with other bytes,
or one that would leave a gap, is refused. server/services/recordings.py joins the segments into one
recording for download.
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from typing import Iterator

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from crossview.server.store.archives import ZipLimits, check_zip
from crossview.server.store.blobs import BlobStore, StagedBlob
from crossview.server.store.db import Database
from crossview.server.core.domain import Conflict, Invalid, NotFound
from crossview.server.core.run_states import HOLD, TRANSITIONS, lease_refusal
from crossview.server.store.models import Checkpoint, MetricPoint, RecordingChunk, Run, RunClaim, Worker, utcnow
from crossview.server.store.common import insert_ignoring_duplicates, record_blobs
from crossview.server.store.runs import move_run

LOG_TAIL_CHARS = 64 * 1024


@dataclass(frozen=True)
class WorkerInfo:
    id: int
    name: str
    host: str
    device: str
    torch_version: str
    token_id: int | None


@dataclass(frozen=True)
class CheckpointRef:
    run_id: int
    iteration: int
    sha256: str
    size: int


@dataclass(frozen=True)
class ChunkRef:
    segment: int
    offset: int
    size: int
    sha256: str


def _size(data: bytes | StagedBlob) -> int:
    return data.size if isinstance(data, StagedBlob) else len(data)


class WorkerRunStore:
    def __init__(self, db: Database, blobs: BlobStore):
        self.db = db
        self.blobs = blobs

    @contextmanager
    def _holding(self, run_id: int, worker_id: int, attempt: int,
                 staged: tuple[StagedBlob, ...] = ()) -> Iterator[Session]:
        """A write transaction in which ``worker_id`` holds the run as ``attempt`` (its row locked;
        Refused naming why otherwise), after publishing ``staged`` (removed again if it fails)."""
        with self.blobs.publishing(staged), self.db.write() as s:
            move_run(s, run_id, HOLD, lease=(worker_id, attempt))
            yield s

    def lease_refusal(self, run_id: int, worker_id: int, attempt: int) -> str | None:
        """Why ``worker_id`` may not write to the run as ``attempt`` (None: it may), read once and
        decided by the lease rule (server/core/run_states.py); NotFound when there is no such run.
        For the upload routes, which answer before they read a body (docs/security/memory.md)."""
        with self.db.read() as s:
            row = s.get(Run, run_id)
            if row is None:
                raise NotFound(f"run {run_id} not found")
            return lease_refusal(run_id, row.state, row.attempt, row.lease_owner, worker_id, attempt)

    # ---------------------------------------------------------------- workers
    def worker(self, worker_id: int) -> WorkerInfo:
        with self.db.read() as s:
            row = s.get(Worker, worker_id)
            if row is None:
                raise NotFound(f"worker {worker_id} not found (register first)")
            return WorkerInfo(row.id, row.name, row.host, row.device, row.torch_version, row.token_id)

    def workers(self, after: int | None = None, limit: int = 100) -> list[tuple[WorkerInfo, datetime, datetime]]:
        """Registered workers in id order after ``after`` (the cursor), each with when it registered
        and when it was last seen (its last claim or heartbeat)."""
        query = select(Worker).order_by(Worker.id).limit(limit)
        if after is not None:
            query = query.where(Worker.id > after)
        with self.db.read() as s:
            return [(WorkerInfo(r.id, r.name, r.host, r.device, r.torch_version, r.token_id), r.registered_at,
                     r.last_seen_at) for r in s.scalars(query)]

    # ---------------------------------------------------------------- metrics and log
    def add_metrics(self, run_id: int, worker_id: int, attempt: int,
                    points: list[tuple[str, int, float]]) -> int:
        """Store points, keeping any (run, name, iteration) already stored; returns how many were new."""
        rows = [{"run_id": run_id, "name": n, "iteration": int(i), "value": float(v)} for n, i, v in points]
        with self._holding(run_id, worker_id, attempt) as s:
            return insert_ignoring_duplicates(s, MetricPoint, rows)

    def set_log_tail(self, run_id: int, worker_id: int, attempt: int, text: str) -> None:
        with self.db.write() as s:
            move_run(s, run_id, HOLD, {"log_tail": text[-LOG_TAIL_CHARS:]}, lease=(worker_id, attempt))

    def log_tail(self, run_id: int) -> str:
        with self.db.read() as s:
            row = s.get(Run, run_id)
            if row is None:
                raise NotFound(f"run {run_id} not found")
            return row.log_tail or ""

    # ---------------------------------------------------------------- recording chunks
    def _staged(self, data: bytes | StagedBlob, media_type: str) -> StagedBlob:
        """An upload as a staged blob: bytes are staged here; a request body comes spooled already
        (server/api/routes/worker.py), and whoever spooled it discards it if this store refuses it."""
        return data if isinstance(data, StagedBlob) else self.blobs.stage_bytes(data, media_type)

    def add_chunk(self, run_id: int, worker_id: int, attempt: int, segment: int, offset: int,
                  data: bytes | StagedBlob) -> tuple[ChunkRef, bool]:
        """Store ``data`` at ``offset`` of the run's segment; returns the chunk and whether it was new."""
        if segment != attempt:
            raise Invalid(f"segment: attempt {attempt} writes segment {attempt}, not {segment}")
        if offset < 0:
            raise Invalid(f"offset: must be >= 0, got {offset}")
        if not _size(data):
            raise Invalid("body: an empty chunk")
        staged = self._staged(data, "application/octet-stream")
        with self._holding(run_id, worker_id, attempt, (staged,)) as s:
            same = s.get(RecordingChunk, (run_id, segment, offset))
            if same is not None:
                if same.blob_sha256 == staged.sha256:
                    return ChunkRef(segment, offset, same.size, same.blob_sha256), False
                raise Conflict(f"offset: run {run_id} segment {segment} holds other bytes at offset {offset}")
            end = s.scalar(select(func.max(RecordingChunk.offset + RecordingChunk.size))
                           .where(RecordingChunk.run_id == run_id, RecordingChunk.segment == segment)) or 0
            if offset != end:
                raise Conflict(f"offset: run {run_id} segment {segment} holds {end} bytes; the next chunk "
                               f"starts at {end}, not {offset}")
            record_blobs(s, [staged])
            s.add(RecordingChunk(run_id=run_id, segment=segment, offset=offset, size=staged.size,
                                 blob_sha256=staged.sha256, created_at=utcnow()))
            return ChunkRef(segment, offset, staged.size, staged.sha256), True

    def chunks(self, run_id: int) -> list[ChunkRef]:
        """Every chunk of the run, by segment then offset."""
        with self.db.read() as s:
            if s.get(Run, run_id) is None:
                raise NotFound(f"run {run_id} not found")
            rows = s.execute(select(RecordingChunk).where(RecordingChunk.run_id == run_id)
                             .order_by(RecordingChunk.segment, RecordingChunk.offset)).scalars()
            return [ChunkRef(r.segment, r.offset, r.size, r.blob_sha256) for r in rows]

    # ---------------------------------------------------------------- checkpoints
    def add_checkpoint(self, run_id: int, worker_id: int, attempt: int, iteration: int,
                       data: bytes | StagedBlob) -> tuple[CheckpointRef, bool]:
        """Keep a checkpoint; one already stored for this iteration (a replay) stays as it was."""
        if iteration < 1:
            raise Invalid(f"iteration: must be >= 1, got {iteration}")
        if not _size(data):
            raise Invalid("body: an empty checkpoint")
        staged = self._staged(data, "application/octet-stream")
        with self._holding(run_id, worker_id, attempt, (staged,)) as s:
            same = s.scalars(select(Checkpoint).where(Checkpoint.run_id == run_id,
                                                      Checkpoint.iteration == iteration)).one_or_none()
            if same is not None:
                return self._ref(s, same), False
            record_blobs(s, [staged])
            row = Checkpoint(run_id=run_id, iteration=iteration, blob_sha256=staged.sha256, created_at=utcnow())
            s.add(row)
            s.flush()
            return CheckpointRef(run_id, iteration, staged.sha256, staged.size), True

    def latest_checkpoint(self, run_id: int, session: Session | None = None) -> CheckpointRef | None:
        if session is None:
            with self.db.read() as s:
                return self.latest_checkpoint(run_id, s)
        row = session.scalars(select(Checkpoint).where(Checkpoint.run_id == run_id)
                              .order_by(Checkpoint.iteration.desc()).limit(1)).one_or_none()
        return self._ref(session, row) if row is not None else None

    @staticmethod
    def _ref(s: Session, row: Checkpoint) -> CheckpointRef:
        from crossview.server.store.models import Blob

        blob = s.get(Blob, row.blob_sha256)
        return CheckpointRef(row.run_id, row.iteration, row.blob_sha256, blob.size if blob else 0)

    # ---------------------------------------------------------------- predictions
    def add_predictions(self, run_id: int, worker_id: int, attempt: int, data: bytes | StagedBlob, *,
                        limits: ZipLimits) -> str:
        """Keep the run's predictions zip (server/store/predictions.py), once it is within ``limits``
        (server/store/archives.py); returns the sha256 the worker's result then names under
        ``predictions_sha256``."""
        staged = self._staged(data, "application/zip")
        try:
            if "predictions.json" not in check_zip(staged.tmp_path, limits):
                raise Invalid("body: the predictions zip holds no predictions.json")
        except Invalid:
            if not isinstance(data, StagedBlob):
                staged.discard()
            raise
        with self._holding(run_id, worker_id, attempt, (staged,)) as s:
            record_blobs(s, [staged])
        return staged.sha256

    # ---------------------------------------------------------------- giving a run back
    def release(self, run_id: int, worker_id: int, attempt: int, now: datetime | None = None) -> str:
        """running -> queued at once (a worker stopping on SIGTERM): the next claim resumes it
        from its last checkpoint, without waiting for the lease to lapse. Returns the new state."""
        with self.db.write() as s:
            return move_run(s, run_id, TRANSITIONS["release"], {}, lease=(worker_id, attempt), now=now).state

    def claim_log(self, run_id: int | None = None) -> list[tuple[int, int, int | None, str | None]]:
        """(run, attempt, worker, outcome) rows of the claim log, in order."""
        query = select(RunClaim.run_id, RunClaim.attempt, RunClaim.worker_id, RunClaim.outcome) \
            .order_by(RunClaim.run_id, RunClaim.attempt)
        if run_id is not None:
            query = query.where(RunClaim.run_id == run_id)
        with self.db.read() as s:
            return [tuple(r) for r in s.execute(query)]
