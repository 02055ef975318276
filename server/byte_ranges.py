"""A run's ``.rrd`` as one byte stream: its segments (one per attempt) in order, each the
contiguous prefix of its chunks from offset 0, so a reader never sees a hole while a worker is
still uploading. Rerun reads concatenated ``.rrd`` streams as one recording (same recording id).

HTTP byte ranges (one range per request; RFC 9110 lets a server answer a multi-range request
with the whole body) and an ETag that changes whenever the stream grows.
"""
from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from typing import Iterator

from server.blobs import BlobStore
from server.stores.run_files import ChunkEntry

RANGE = re.compile(r"^bytes=(\d*)-(\d*)$")
READ = 1 << 20


@dataclass(frozen=True)
class Piece:
    """``length`` bytes of blob ``sha256`` from ``skip``; together the pieces are the stream."""

    sha256: str
    skip: int
    length: int


def stream_pieces(chunks: list[ChunkEntry]) -> list[Piece]:
    pieces: list[Piece] = []
    segment, expected = None, 0
    for chunk in chunks:  # ordered by segment, offset
        if chunk.segment != segment:
            segment, expected = chunk.segment, 0
        if expected < 0 or chunk.offset > expected:
            expected = -1  # a hole: the rest of this segment waits for the missing chunk
            continue
        end = chunk.offset + chunk.size
        if end <= expected:
            continue  # already covered by an earlier chunk
        skip = expected - chunk.offset
        pieces.append(Piece(chunk.sha256, skip, chunk.size - skip))
        expected = end
    return pieces


def etag(run_id: int, pieces: list[Piece]) -> str:
    digest = hashlib.sha256(f"run {run_id}".encode())
    for p in pieces:
        digest.update(f"{p.sha256}:{p.skip}:{p.length};".encode())
    return f'"rrd-{digest.hexdigest()[:32]}"'


class RangeNotSatisfiable(Exception):
    pass


def parse_range(header: str | None, total: int) -> tuple[int, int] | None:
    """``(start, end)`` inclusive for a single ``bytes=`` range; None means the whole body.

    Raises RangeNotSatisfiable when the range lies wholly past the end (answer 416).
    A header that is not one well-formed byte range is ignored, as RFC 9110 allows.
    """
    if not header:
        return None
    match = RANGE.match(header.strip())
    if match is None or match.groups() == ("", ""):
        return None
    first, last = match.groups()
    if first == "":  # the final N bytes
        n = int(last)
        if n == 0:
            raise RangeNotSatisfiable()
        return max(0, total - n), total - 1
    start = int(first)
    end = total - 1 if last == "" else min(int(last), total - 1)
    if last != "" and int(last) < start:
        return None  # invalid: ignored
    if start >= total:
        raise RangeNotSatisfiable()
    return start, end


def read_range(blobs: BlobStore, pieces: list[Piece], start: int, end: int) -> Iterator[bytes]:
    """The stream's bytes ``start..end`` (inclusive), read piece by piece."""
    position = 0
    for piece in pieces:
        lo, hi = position, position + piece.length  # this piece covers [lo, hi)
        position = hi
        if hi <= start:
            continue
        if lo > end:
            break
        take_from = max(start, lo) - lo
        take_to = min(end + 1, hi) - lo
        with blobs.open(piece.sha256) as fh:
            fh.seek(piece.skip + take_from)
            left = take_to - take_from
            while left > 0:
                data = fh.read(min(READ, left))
                if not data:
                    raise IOError(f"blob {piece.sha256} is shorter than its recorded size")
                left -= len(data)
                yield data
