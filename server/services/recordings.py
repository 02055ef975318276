"""A run's recording as one ``.rrd``, from the segments its attempts uploaded.

One attempt (one segment) is its chunks concatenated: exactly the file the worker is writing,
valid at every chunk boundary (the worker uploads only after a flush) and finished with rerun's
footer when the attempt closed it. Several attempts (a run resumed after a lapsed lease) cannot
simply be concatenated: rerun's reader accepts a second stream only after a closed one, and a
killed worker never closed its file. So their chunks are read with rerun's own reader and
written again into one recording (same recording id: the run id), with rerun's own writer.
The result is cached under ``<data dir>/recordings/`` by a key of the chunk list, which is also
the download's ETag: it changes whenever a chunk arrives.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from server.store.blobs import BlobStore
from server.store.worker_runs import ChunkRef

APPLICATION_ID = "crossview"


@dataclass(frozen=True)
class AssembledRecording:
    path: Path
    etag: str
    size: int
    segments: int


def recording_key(run_id: int, chunks: list[ChunkRef]) -> str:
    digest = hashlib.sha256(f"run {run_id}".encode())
    for c in chunks:
        digest.update(f"{c.segment}:{c.offset}:{c.size}:{c.sha256};".encode())
    return digest.hexdigest()[:32]


def _concatenate(blobs: BlobStore, chunks: list[ChunkRef], out) -> None:
    for chunk in chunks:
        with blobs.open(chunk.sha256) as fh:
            while block := fh.read(1 << 20):
                out.write(block)


def _merge_segments(blobs: BlobStore, run_id: int, segments: dict[int, list[ChunkRef]], out_path: Path,
                    work: Path) -> None:
    import warnings

    import rerun as rr
    from rerun.chunk import RrdReader

    stream = rr.RecordingStream(APPLICATION_ID, recording_id=str(run_id))
    stream.save(out_path)
    try:
        for segment in sorted(segments):
            part = work / f"segment-{segment}.rrd"
            with open(part, "wb") as fh:
                _concatenate(blobs, segments[segment], fh)
            with warnings.catch_warnings():
                # An unclosed segment (a killed worker's) has no footer; the reader says so and scans it.
                warnings.simplefilter("ignore")
                stream.send_chunks(list(RrdReader(part).stream()))
            part.unlink()
        stream.flush()
    finally:
        stream.disconnect()


def assemble(blobs: BlobStore, cache_dir: Path, run_id: int, chunks: list[ChunkRef]) -> AssembledRecording | None:
    """The run's recording as one file (None when no chunk arrived yet)."""
    if not chunks:
        return None
    key = recording_key(run_id, chunks)
    cache_dir.mkdir(parents=True, exist_ok=True)
    final = cache_dir / f"run-{run_id}-{key}.rrd"
    segments: dict[int, list[ChunkRef]] = {}
    for c in chunks:
        segments.setdefault(c.segment, []).append(c)
    if not final.is_file():
        work = Path(tempfile.mkdtemp(prefix=f"run-{run_id}-", dir=cache_dir))
        try:
            staged = work / "recording.rrd"
            if len(segments) == 1:
                with open(staged, "wb") as fh:
                    _concatenate(blobs, chunks, fh)
                    fh.flush()
                    os.fsync(fh.fileno())
            else:
                _merge_segments(blobs, run_id, segments, staged, work)
            os.replace(staged, final)
        finally:
            for leftover in work.glob("*"):
                leftover.unlink(missing_ok=True)
            work.rmdir()
        for old in cache_dir.glob(f"run-{run_id}-*.rrd"):
            if old != final:
                old.unlink(missing_ok=True)
    return AssembledRecording(final, key, final.stat().st_size, len(segments))
