"""The blob collector: the one place a blob that was ever committed loses its file.

A blob file goes when no committed row names it and it is older than the grace period
(``CROSSVIEW_BLOB_GRACE_SECONDS``): the rows that name blobs are every column with a foreign key
to ``blobs.sha256`` (images, thumbnails, masks, recording chunks, checkpoints; read from the
models, so a new one counts without a change here) and the predictions a run's result names.
The grace period covers what is between a file's placing and the commit of the row naming it,
in this process or another one on the same folder: nothing that young is touched, and a call
that relies on an old file puts a fresh copy of its own in place first (server/store/blobs.py).

One pass, safe beside other server processes (their uploads and their own collectors):

1. every file older than the grace period that no committed row names is a candidate;
2. each candidate is renamed into ``blobs/.trash`` (another collector that took it first wins);
   one that turns out young (an upload placed a fresh copy meanwhile) is linked back at once;
3. one write transaction looks again at what names the rest, and deletes the ``blobs`` rows of
   what nothing names and nobody recorded within the grace period (a Postgres upload that
   records the blob meanwhile refreshes ``recorded_at`` and is waited for);
4. the files of the deleted rows (and the rowless ones) are unlinked; the others linked back.

Temporary files of ``blobs/.tmp`` (uploads being written, spool files) older than the grace
period are removed at start (:meth:`BlobCollector.sweep_temporary`); a trash entry left by a
collector that died mid-pass is settled on the next pass. While a file ``blobs/.hold`` exists
no pass removes anything (a backup copying the database, then the blobs: docs/service.md).
"""
from __future__ import annotations

import logging
import os
import shutil
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable

from sqlalchemy import Column, delete, select
from sqlalchemy.orm import Session

from crossview.server.store.blobs import SHA256_RE, BlobStore
from crossview.server.store.db import Database
from crossview.server.store.models import Base, Blob, Run
from crossview.server.store.predictions import PREDICTIONS_KEY

log = logging.getLogger("crossview.blobs")
BATCH = 500
HOLD = ".hold"  # while this file is in the blob folder, nothing is collected


def blob_columns() -> list[Column]:
    """Every column of the models that names a blob (a foreign key to ``blobs.sha256``)."""
    return [column for table in Base.metadata.sorted_tables for column in table.columns
            if any(fk.column.table.name == "blobs" and fk.column.name == "sha256" for fk in column.foreign_keys)]


def referenced(session: Session, shas: Iterable[str]) -> set[str]:
    """The ones of ``shas`` a committed row names."""
    shas = list(shas)
    named: set[str] = set()
    for start in range(0, len(shas), BATCH):
        batch = shas[start:start + BATCH]
        for column in blob_columns():
            named.update(session.scalars(select(column).where(column.in_(batch)).distinct()))
        predictions = Run.result[PREDICTIONS_KEY].as_string()
        named.update(session.scalars(select(predictions).where(predictions.in_(batch)).distinct()))
    return named


def _newest(folder: str) -> float:
    """The latest modification time of ``folder`` and everything in it."""
    newest = os.stat(folder).st_mtime
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            try:
                newest = max(newest, os.stat(os.path.join(root, name), follow_symlinks=False).st_mtime)
            except FileNotFoundError:
                continue
    return newest


@dataclass
class Collected:
    removed: list[str] = field(default_factory=list)  # files (and rows) removed
    kept: int = 0                                      # candidates that turned out named or young again


class BlobCollector:
    def __init__(self, db: Database, blobs: BlobStore, grace_seconds: float):
        self.db = db
        self.blobs = blobs
        self.grace = grace_seconds

    def sweep_temporary(self) -> int:
        """Remove what ``blobs/.tmp`` holds that is older than the grace period (a file, or a
        folder of an upload's work, e.g. a video being decoded, none of whose files is younger);
        returns how many entries went."""
        cutoff = time.time() - self.grace
        removed = 0
        for entry in os.scandir(self.blobs.tmp):
            try:
                if entry.is_dir(follow_symlinks=False):
                    if _newest(entry.path) < cutoff:
                        shutil.rmtree(entry.path)
                        removed += 1
                elif entry.stat(follow_symlinks=False).st_mtime < cutoff:
                    os.unlink(entry.path)
                    removed += 1
            except FileNotFoundError:
                continue
        if removed:
            log.info("removed %d stale temporary file(s) and folder(s) from %s", removed, self.blobs.tmp)
        return removed

    @property
    def held(self) -> bool:
        return (self.blobs.root / HOLD).exists()

    def collect(self) -> Collected:
        """One pass over the blob folder (module docstring); none while ``blobs/.hold`` exists."""
        cutoff = time.time() - self.grace
        out = Collected()
        if self.held:
            log.info("blob collection skipped: %s exists", self.blobs.root / HOLD)
            return out
        self._settle_trash(cutoff)
        old: list[str] = []
        for sha, st in self.blobs.files():
            if st.st_mtime < cutoff:
                old.append(sha)
            if len(old) >= BATCH:
                self._collect_batch(old, cutoff, out)
                old = []
        if old:
            self._collect_batch(old, cutoff, out)
        if out.removed:
            log.info("collected %d blob(s) no committed row names", len(out.removed))
        return out

    def _collect_batch(self, shas: list[str], cutoff: float, out: Collected) -> None:
        with self.db.read() as s:
            candidates = set(shas) - referenced(s, shas)
        taken: dict[str, Path] = {}
        for sha in sorted(candidates):
            path = self.blobs.take(sha)
            if path is None:
                continue  # another collector took it
            if path.stat().st_mtime >= cutoff:
                self.blobs.put_back(path, sha)  # an upload placed a fresh copy meanwhile
                out.kept += 1
            else:
                taken[sha] = path
        if not taken:
            return
        try:
            doomed = self._forget(set(taken), cutoff)
        except Exception:
            for sha, path in taken.items():
                self.blobs.put_back(path, sha)
            raise
        for sha, path in taken.items():
            if sha in doomed:
                path.unlink()
                out.removed.append(sha)
            else:
                self.blobs.put_back(path, sha)
                out.kept += 1

    def _forget(self, shas: set[str], cutoff: float) -> set[str]:
        """In one write transaction: which of ``shas`` nothing names now, their rows deleted."""
        limit = datetime.fromtimestamp(cutoff, timezone.utc)
        with self.db.write() as s:
            named = referenced(s, shas)
            rows = dict(s.execute(select(Blob.sha256, Blob.recorded_at).where(Blob.sha256.in_(sorted(shas)))).all())
            doomed = {sha for sha in shas - named if sha not in rows or rows[sha] < limit}
            with_rows = sorted(doomed & rows.keys())
            if with_rows:
                deleted = set(s.scalars(delete(Blob).where(Blob.sha256.in_(with_rows), Blob.recorded_at < limit)
                                        .returning(Blob.sha256)))
                doomed -= set(with_rows) - deleted
            return doomed

    def _settle_trash(self, cutoff: float) -> None:
        """Entries a collector left in the trash when it died (renamed in longer ago than the
        grace period): linked back where a committed row names them, removed otherwise."""
        left = {}
        for entry in os.scandir(self.blobs.trash):
            sha = entry.name.split(".", 1)[0]
            if not SHA256_RE.match(sha):
                continue
            try:
                if entry.stat(follow_symlinks=False).st_ctime < cutoff:
                    left[entry.path] = sha
            except FileNotFoundError:
                continue
        if not left:
            return
        with self.db.read() as s:
            named = referenced(s, set(left.values()))
        for path, sha in left.items():
            if sha in named:
                self.blobs.put_back(Path(path), sha)
            else:
                Path(path).unlink(missing_ok=True)
