"""Content-addressed files under ``<data dir>/blobs/``: ``ab/cdef...`` named by their sha256.

A blob is written to a temporary file in ``blobs/.tmp`` while it is hashed (a request body as
it arrives: :class:`Spool`), fsynced, and only renamed into place by :meth:`BlobStore.publishing`,
around the database transaction that records it: if that transaction fails, the files it brought in are removed again, so a failed
request leaves neither a row nor a file. No file name ever comes from user input.

Several server processes may share one blob folder (docs/service.md, "Postgres"), so no process
may remove a file another one relies on. A file is placed by a hard link that fails where a file
already is (then this call created it) or, where one is, replaced by this call's own copy (the
same bytes, a fresh inode and modification time): a call that relies on a file has always put
its own inode there. Only two things ever remove a published file, both by first renaming it into
``blobs/.trash`` and looking at what they took: a failed :meth:`BlobStore.publishing` takes back a
file it created only while it is still its own inode (anyone who came since replaced it), and the
garbage collector (server/store/blob_gc.py) takes what no committed row names and is older than the
grace period. Whatever either took by mistake it links back.
"""
from __future__ import annotations

import hashlib
import os
import re
import tempfile
import uuid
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
        # Where a file goes for the moment its remover looks at what it took (module docstring).
        self.trash = self.root / ".trash"
        self.trash.mkdir(exist_ok=True)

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
        """Put the staged files in place, then run the block (the transaction recording them).

        If the block raises, every file this call created (none was there) is taken back while it
        is still this call's own, and the error propagates; a file that was there, or that another
        call placed since, stays. Temporary files are gone either way.
        """
        staged = list(staged)
        created: list[tuple[str, int]] = []  # (sha256, inode) of the files this call created
        try:
            placed: set[str] = set()
            for blob in staged:
                if blob.tmp_path is None or blob.sha256 in placed:
                    continue
                placed.add(blob.sha256)
                final = self.path(blob.sha256)
                final.parent.mkdir(exist_ok=True)
                inode = blob.tmp_path.stat().st_ino
                try:
                    os.link(blob.tmp_path, final)
                    created.append((blob.sha256, inode))
                except FileExistsError:
                    # Ours instead, fresh: the collector leaves a file younger than its grace period.
                    os.replace(blob.tmp_path, final)
                    blob.tmp_path = None
                _fsync_dir(final.parent)
                blob.discard()
            yield staged
        except BaseException:
            for sha, inode in created:
                self._take_back(sha, inode)
            raise
        finally:
            for blob in staged:
                blob.discard()

    def _take_back(self, sha256: str, inode: int) -> None:
        """Remove the file of ``sha256`` if it is still the inode this process created."""
        taken = self.take(sha256)
        if taken is None:
            return
        if taken.stat().st_ino == inode:
            taken.unlink()
        else:
            self.put_back(taken, sha256)

    def take(self, sha256: str) -> Path | None:
        """Rename the file of ``sha256`` into the trash folder; its new path, or None when it is gone."""
        taken = self.trash / f"{sha256}.{uuid.uuid4().hex}"
        try:
            os.rename(self.path(sha256), taken)
        except FileNotFoundError:
            return None
        return taken

    def put_back(self, taken: Path, sha256: str) -> None:
        """Link a taken file back as ``sha256`` unless another copy is in place now; the trash entry goes."""
        final = self.path(sha256)
        final.parent.mkdir(exist_ok=True)
        try:
            os.link(taken, final)
        except FileExistsError:
            pass
        taken.unlink()

    def files(self) -> Iterator[tuple[str, os.stat_result]]:
        """Every published file: (sha256, its stat), one folder at a time."""
        for folder in sorted(self.root.iterdir()):
            if len(folder.name) != 2 or not folder.is_dir():
                continue
            for entry in os.scandir(folder):
                sha = folder.name + entry.name
                if SHA256_RE.match(sha):
                    try:
                        yield sha, entry.stat(follow_symlinks=False)
                    except FileNotFoundError:
                        continue

    def open(self, sha256: str) -> BinaryIO:
        return self.path(sha256).open("rb")

    def read_bytes(self, sha256: str) -> bytes:
        return self.path(sha256).read_bytes()
