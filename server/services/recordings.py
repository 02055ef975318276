"""A run's recording as one ``.rrd``, from the segments its attempts uploaded, served without
rewriting what grows.

One attempt (one segment) is its chunks concatenated: exactly the file the worker is writing,
valid at every chunk boundary (the worker uploads only after a flush) and finished with rerun's
footer when the attempt closed it. A recording of one segment is served straight from its chunk
blobs: nothing is written, whatever its size or how often it is read.

Several attempts (a run resumed after a lapsed lease) cannot simply be concatenated: rerun's
reader accepts a second stream only after a closed one (a killed worker never closed its file),
and a file that ends with a footer is read through that footer, which knows one stream only.
So, while the last segment grows (no footer yet), the recording is each earlier segment as a
closed stream (the segment itself when its worker closed it, else a copy read with rerun's
reader and written again with rerun's writer, written once: an earlier segment never grows
again) followed by the last segment's chunks as they are. Once the last segment is closed (the
run's end), all segments are read and written again into one recording (same recording id: the
run id), once, and that file is kept. Every byte a reader gets was written at most twice, and
the cache under ``<data dir>/recordings/`` holds files named by a key of the chunks they hold.
The key of the whole chunk list is the download's ETag: it changes whenever a chunk arrives.
"""
from __future__ import annotations

import bisect
import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Iterator

from crossview.server.store.blobs import BlobStore
from crossview.server.store.worker_runs import ChunkRef

APPLICATION_ID = "crossview"
# How the stream a rerun file sink closes ends (rerun 0.41: its stream footer's identifier and
# version); a file still being written ends with a message instead.
RRD_END = b"RRF2FOOT\x01\x00\x00\x00"
READ = 1 << 20


@dataclass(frozen=True)
class Part:
    """A file that is a piece of the served recording: a chunk's blob, or a file of the cache
    (``cached``: a newer recording of the run may remove it)."""

    path: Path
    size: int
    cached: bool = False


@dataclass(frozen=True)
class ServedRecording:
    """The recording as the concatenation of ``parts``: ``size`` bytes in all."""

    parts: tuple[Part, ...]
    etag: str
    size: int
    segments: int

    def read(self, start: int, end: int) -> Iterator[bytes]:
        """Bytes ``start..end`` (inclusive), a block at a time. The cache's files are opened at the
        call (an open file survives its removal by a newer recording); chunk blobs, which stay as
        long as their run, as they are reached."""
        held = {k: open(p.path, "rb") for k, p in enumerate(self.parts) if p.cached}
        return self._read(start, end, held)

    def _read(self, start: int, end: int, held: dict[int, BinaryIO]) -> Iterator[bytes]:
        try:
            yield from self._blocks(start, end, held)
        finally:
            for fh in held.values():
                fh.close()

    def _blocks(self, start: int, end: int, held: dict[int, BinaryIO]) -> Iterator[bytes]:
        ends = []
        total = 0
        for part in self.parts:
            total += part.size
            ends.append(total)
        k = bisect.bisect_right(ends, start)
        offset = start - (ends[k - 1] if k else 0)
        left = end - start + 1
        while left > 0:
            with held.pop(k, None) or open(self.parts[k].path, "rb") as fh:
                fh.seek(offset)
                want = min(left, self.parts[k].size - offset)
                while want > 0:
                    data = fh.read(min(READ, want))
                    if not data:
                        raise IOError(f"{self.parts[k].path} is shorter than its size was")
                    want -= len(data)
                    left -= len(data)
                    yield data
            k, offset = k + 1, 0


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
            while block := fh.read(READ):
                out.write(block)


def _closed(blobs: BlobStore, chunks: list[ChunkRef]) -> bool:
    """Whether the segment's stream was closed (it ends with rerun's footer)."""
    tail = b""
    for chunk in reversed(chunks):
        with blobs.open(chunk.sha256) as fh:
            fh.seek(max(0, chunk.size - (len(RRD_END) - len(tail))))
            tail = fh.read() + tail
        if len(tail) >= len(RRD_END):
            break
    return tail.endswith(RRD_END)


def _rewrite(blobs: BlobStore, run_id: int, segments: list[list[ChunkRef]], out_path: Path, work: Path) -> None:
    """``segments`` read with rerun's reader and written again as one closed recording."""
    import warnings

    import rerun as rr
    from rerun.chunk import RrdReader

    stream = rr.RecordingStream(APPLICATION_ID, recording_id=str(run_id))
    stream.save(out_path)
    try:
        for k, chunks in enumerate(segments):
            part = work / f"segment-{k}.rrd"
            with open(part, "wb") as fh:
                _concatenate(blobs, chunks, fh)
            with warnings.catch_warnings():
                # An unclosed segment (a killed worker's) has no footer; the reader says so and scans it.
                warnings.simplefilter("ignore")
                stream.send_chunks(list(RrdReader(part).stream()))
            part.unlink()
        stream.flush()
    finally:
        stream.disconnect()


def _cached(cache_dir: Path, name: str, write) -> Part:
    """The cache file ``name``, written by ``write(path, work folder)`` if it is not there yet."""
    final = cache_dir / name
    if not final.is_file():
        work = Path(tempfile.mkdtemp(prefix=f"{name}-", dir=cache_dir))
        try:
            staged = work / "recording.rrd"
            write(staged, work)
            with open(staged, "rb+") as fh:
                os.fsync(fh.fileno())
            os.replace(staged, final)
        finally:
            for leftover in work.glob("*"):
                leftover.unlink(missing_ok=True)
            work.rmdir()
    return Part(final, final.stat().st_size, cached=True)


def served(blobs: BlobStore, cache_dir: Path, run_id: int, chunks: list[ChunkRef]) -> ServedRecording | None:
    """The run's recording as the parts to serve (None when no chunk arrived yet); writes only
    what the module docstring says is written once."""
    if not chunks:
        return None
    key = recording_key(run_id, chunks)
    segments: dict[int, list[ChunkRef]] = {}
    for c in chunks:
        segments.setdefault(c.segment, []).append(c)
    order = sorted(segments)
    if len(order) == 1:
        parts = [Part(blobs.path(c.sha256), c.size) for c in chunks]
    else:
        cache_dir.mkdir(parents=True, exist_ok=True)
        if _closed(blobs, segments[order[-1]]):
            name = f"run-{run_id}-{key}.rrd"
            parts = [_cached(cache_dir, name, lambda out, work: _rewrite(
                blobs, run_id, [segments[s] for s in order], out, work))]
            for old in cache_dir.glob(f"run-{run_id}-*.rrd"):
                if old.name != name:
                    old.unlink(missing_ok=True)
        else:
            parts = []
            for segment in order[:-1]:
                if _closed(blobs, segments[segment]):
                    parts += [Part(blobs.path(c.sha256), c.size) for c in segments[segment]]
                else:
                    name = f"run-{run_id}-segment-{segment}-{recording_key(run_id, segments[segment])}.rrd"
                    parts.append(_cached(cache_dir, name, lambda out, work, s=segment: _rewrite(
                        blobs, run_id, [segments[s]], out, work)))
            parts += [Part(blobs.path(c.sha256), c.size) for c in segments[order[-1]]]
    return ServedRecording(tuple(parts), key, sum(p.size for p in parts), len(order))


def assemble(blobs: BlobStore, cache_dir: Path, run_id: int, chunks: list[ChunkRef]) -> AssembledRecording | None:
    """The run's recording as one file of the cache, for readers that want a path (the served
    bytes, written out; GET streams :func:`served` instead)."""
    recording = served(blobs, cache_dir, run_id, chunks)
    if recording is None:
        return None
    if len(recording.parts) == 1 and recording.parts[0].path.parent == cache_dir:
        path = recording.parts[0].path
    else:
        cache_dir.mkdir(parents=True, exist_ok=True)

        def write(out: Path, _work: Path) -> None:
            with open(out, "wb") as fh:
                for block in recording.read(0, recording.size - 1):
                    fh.write(block)

        path = _cached(cache_dir, f"run-{run_id}-{recording.etag}.rrd", write).path
    return AssembledRecording(path, recording.etag, recording.size, recording.segments)
