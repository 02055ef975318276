"""Content-addressed files under ``<data dir>/blobs/``: ``ab/cdef...`` named by their sha256.

A blob is written to a temporary file in ``blobs/.tmp`` while it is hashed (a request body as
it arrives: :class:`Spool`), fsynced, and only renamed into place by :meth:`BlobStore.publishing`,
around the database transaction that records it: if that transaction fails, the files it brought in are removed again, so a failed
request leaves neither a row nor a file. No file name ever comes from user input.
"""
from __future__ import annotations

import hashlib
import os
import re
import tempfile
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Iterable, Iterator

SHA256_RE = re.compile(r"^[0-9a-f]{64}$")
CHUNK = 1 << 20


class BlobTooLarge(Exception):
    def __init__(self, limit: int):
        super().__init__(f"larger than the limit of {limit} bytes")
        self.limit = limit


@dataclass
class StagedBlob:
    """A hashed, fsynced temporary file waiting to be published as ``sha256``."""

    sha256: str
    size: int
    media_type: str
    tmp_path: Path | None

    def discard(self) -> None:
        if self.tmp_path is not None:
            self.tmp_path.unlink(missing_ok=True)
            self.tmp_path = None


class Spool:
    """A blob being written: :meth:`write` its pieces as they come (hashed on the way, refused past
    ``max_bytes``), then :meth:`finish` (fsync; the StagedBlob to publish) or :meth:`abort`."""

    def __init__(self, tmp: Path, media_type: str, max_bytes: int | None = None):
        fd, path = tempfile.mkstemp(dir=tmp, prefix="blob-")
        self._file = os.fdopen(fd, "wb")
        self.path = Path(path)
        self.media_type = media_type
        self.max_bytes = max_bytes
        self.size = 0
        self._digest = hashlib.sha256()

    def write(self, chunk: bytes) -> None:
        self.size += len(chunk)
        if self.max_bytes is not None and self.size > self.max_bytes:
            raise BlobTooLarge(self.max_bytes)
        self._digest.update(chunk)
        self._file.write(chunk)

    def finish(self) -> StagedBlob:
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        return StagedBlob(self._digest.hexdigest(), self.size, self.media_type, self.path)

    def abort(self) -> None:
        self._file.close()
        self.path.unlink(missing_ok=True)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class BlobStore:
    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.tmp = self.root / ".tmp"
        self.tmp.mkdir(parents=True, exist_ok=True)
        # sha -> number of open publishing() blocks that brought it in: a failed block removes a
        # file only when no other block is about to record it.
        self._inflight: dict[str, int] = {}
        self._lock = threading.Lock()

    def path(self, sha256: str) -> Path:
        if not SHA256_RE.match(sha256):
            raise ValueError(f"not a sha256: {sha256!r}")
        return self.root / sha256[:2] / sha256[2:]

    def exists(self, sha256: str) -> bool:
        return self.path(sha256).is_file()

    def spool(self, media_type: str, *, max_bytes: int | None = None) -> "Spool":
        """A temporary file in ``blobs/.tmp`` to write a blob into as it arrives (a request body)."""
        return Spool(self.tmp, media_type, max_bytes)

    def stage_stream(self, stream: BinaryIO | Iterable[bytes], media_type: str, *,
                     max_bytes: int | None = None) -> StagedBlob:
        """Copy ``stream`` (a file object or an iterable of bytes) to a temporary file, hashing it."""
        chunks = iter(lambda: stream.read(CHUNK), b"") if hasattr(stream, "read") else stream
        spool = self.spool(media_type, max_bytes=max_bytes)
        try:
            for chunk in chunks:
                spool.write(chunk)
            return spool.finish()
        except BaseException:
            spool.abort()
            raise

    def stage_bytes(self, data: bytes, media_type: str) -> StagedBlob:
        return self.stage_stream([data], media_type)

    @contextmanager
    def publishing(self, staged: Iterable[StagedBlob]) -> Iterator[list[StagedBlob]]:
        """Rename the staged files into place, then run the block (the transaction recording them).

        If the block raises, every file this call created (not one that was already there) is
        removed again, and the error propagates. Temporary files are gone either way.
        """
        staged = list(staged)
        created: list[str] = []
        with self._lock:
            for blob in staged:
                self._inflight[blob.sha256] = self._inflight.get(blob.sha256, 0) + 1
        try:
            for blob in staged:
                if blob.tmp_path is None:
                    continue
                final = self.path(blob.sha256)
                if final.is_file():
                    blob.discard()
                    continue
                final.parent.mkdir(exist_ok=True)
                os.replace(blob.tmp_path, final)
                blob.tmp_path = None
                _fsync_dir(final.parent)
                created.append(blob.sha256)
            yield staged
        except BaseException:
            with self._lock:
                for sha in created:
                    if self._inflight.get(sha, 0) <= 1:
                        self.path(sha).unlink(missing_ok=True)
                        self._remove_empty_parent(sha)
            raise
        finally:
            for blob in staged:
                blob.discard()
            with self._lock:
                for blob in staged:
                    left = self._inflight.get(blob.sha256, 1) - 1
                    if left:
                        self._inflight[blob.sha256] = left
                    else:
                        self._inflight.pop(blob.sha256, None)

    def _remove_empty_parent(self, sha256: str) -> None:
        try:
            self.path(sha256).parent.rmdir()
        except OSError:
            pass

    def open(self, sha256: str) -> BinaryIO:
        return self.path(sha256).open("rb")

    def read_bytes(self, sha256: str) -> bytes:
        return self.path(sha256).read_bytes()

    def delete(self, sha256: str) -> None:
        """Remove a blob whose row is gone (garbage collection)."""
        self.path(sha256).unlink(missing_ok=True)
        self._remove_empty_parent(sha256)
