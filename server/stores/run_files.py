"""What a run produced, as stored: checkpoints, recording chunks, its log tail and its predictions.

The worker endpoints (issue "Workers") write these; the run routes read them. The writers here
are all-or-nothing like every store write (blob published around the transaction that records
it) and check, like every worker write, that the writer still holds the run's attempt when one
is named. Predictions are one zip blob (``crossview predict``'s output folder: ``masks/<camera>/
<frame>.png`` and ``predictions.json`` in COCO RLE) whose sha256 the run's result names under
``predictions_sha256``: the worker computes them at the end, where the model is.
"""
from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.blobs import BlobStore, StagedBlob
from server.db import Database
from server.domain import Conflict, NotFound
from server.models import Checkpoint, RecordingChunk, Run, utcnow
from server.stores.common import record_blobs

PREDICTIONS_KEY = "predictions_sha256"


@dataclass(frozen=True)
class CheckpointEntry:
    run_id: int
    iteration: int
    sha256: str


@dataclass(frozen=True)
class ChunkEntry:
    segment: int
    offset: int
    size: int
    sha256: str


class RunFileStore:
    def __init__(self, db: Database, blobs: BlobStore):
        self.db = db
        self.blobs = blobs

    @staticmethod
    def _run(s: Session, run_id: int) -> Run:
        row = s.get(Run, run_id)
        if row is None:
            raise NotFound(f"run {run_id} not found")
        return row

    @staticmethod
    def _check_holder(row: Run, worker_id: int | None, attempt: int | None) -> None:
        if worker_id is None:
            return
        if not (row.state == "running" and row.lease_owner == worker_id and row.attempt == attempt):
            raise Conflict(f"run {row.id}: worker {worker_id} does not hold attempt {attempt}")

    # ---------------------------------------------------------------- reads
    def log(self, run_id: int) -> str:
        with self.db.read() as s:
            return self._run(s, run_id).log_tail or ""

    def latest_checkpoint(self, run_id: int) -> CheckpointEntry | None:
        with self.db.read() as s:
            self._run(s, run_id)
            row = s.scalars(select(Checkpoint).where(Checkpoint.run_id == run_id)
                            .order_by(Checkpoint.iteration.desc()).limit(1)).one_or_none()
            return None if row is None else CheckpointEntry(run_id, row.iteration, row.blob_sha256)

    def recording_chunks(self, run_id: int) -> list[ChunkEntry]:
        """Every chunk of the run's recording, by segment then offset."""
        with self.db.read() as s:
            self._run(s, run_id)
            rows = s.execute(select(RecordingChunk.segment, RecordingChunk.offset, RecordingChunk.size,
                                    RecordingChunk.blob_sha256).where(RecordingChunk.run_id == run_id)
                             .order_by(RecordingChunk.segment, RecordingChunk.offset)).all()
            return [ChunkEntry(*r) for r in rows]

    # ---------------------------------------------------------------- writes (the worker's side)
    def add_checkpoint(self, run_id: int, iteration: int, staged: StagedBlob, *, worker_id: int | None = None,
                       attempt: int | None = None) -> CheckpointEntry:
        with self.blobs.publishing([staged]):
            with self.db.write() as s:
                self._check_holder(self._run(s, run_id), worker_id, attempt)
                record_blobs(s, [staged])
                existing = s.scalars(select(Checkpoint).where(Checkpoint.run_id == run_id,
                                                              Checkpoint.iteration == iteration)).one_or_none()
                if existing is None:
                    s.add(Checkpoint(run_id=run_id, iteration=iteration, blob_sha256=staged.sha256,
                                     created_at=utcnow()))
                else:
                    existing.blob_sha256 = staged.sha256
        return CheckpointEntry(run_id, iteration, staged.sha256)

    def add_recording_chunk(self, run_id: int, segment: int, offset: int, staged: StagedBlob, *,
                            worker_id: int | None = None, attempt: int | None = None) -> ChunkEntry:
        """Store bytes at ``offset`` of ``segment``; the same chunk sent twice is kept once."""
        with self.blobs.publishing([staged]):
            with self.db.write() as s:
                self._check_holder(self._run(s, run_id), worker_id, attempt)
                record_blobs(s, [staged])
                existing = s.get(RecordingChunk, (run_id, segment, offset))
                if existing is None:
                    s.add(RecordingChunk(run_id=run_id, segment=segment, offset=offset, size=staged.size,
                                         blob_sha256=staged.sha256, created_at=utcnow()))
                elif existing.blob_sha256 != staged.sha256:
                    raise Conflict(f"run {run_id}: segment {segment} already has other bytes at offset {offset}")
        return ChunkEntry(segment, offset, staged.size, staged.sha256)

    def set_log(self, run_id: int, text: str, *, worker_id: int | None = None, attempt: int | None = None) -> None:
        with self.db.write() as s:
            row = self._run(s, run_id)
            self._check_holder(row, worker_id, attempt)
            row.log_tail = text
            row.updated_at = utcnow()

    def store_predictions(self, staged: StagedBlob) -> str:
        """Publish a predictions zip; its sha256 goes into the run's result (``predictions_sha256``)."""
        with self.blobs.publishing([staged]):
            with self.db.write() as s:
                record_blobs(s, [staged])
        return staged.sha256
