"""Rigs and their manifests. Every change writes a new manifest version in one transaction; the
versions share their camera, image and mask rows (server/store/models.py): a change inserts rows
for the entries it adds or alters and closes (``to_version``) those it drops or alters, so what a
change stores is proportional to what it changes, not to the rig."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

from sqlalchemy import delete, func, or_, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from crossview.errors import CalibrationError
from crossview.geometry import Camera, ROI

from crossview.server.store.blobs import BlobStore, StagedBlob
from crossview.server.store.db import Database
from crossview.server.core.domain import Conflict, ImageEntry, Manifest, MaskEntry, NotFound, RigSummary, RunRef
from crossview.server.core.manifest import manifest_hash
from crossview.server.store.models import Camera as CameraRow
from crossview.server.store.models import Image as ImageRow
from crossview.server.store.models import Mask as MaskRow
from crossview.server.store.models import Rig as RigRow
from crossview.server.store.models import Blob, RigManifest, Run, utcnow
from crossview.server.store.common import record_blobs

KEEP = object()  # "leave as it is" for optional changes


class ManifestRace(Conflict):
    """Another change landed between the caller's read of the manifest and its commit."""


@dataclass
class ManifestChange:
    """What one request changes; ``None`` fields keep the base manifest's."""

    description: str
    cameras: Sequence[Camera] | None = None
    roi: ROI | None | object = KEEP
    classes: tuple[str, ...] | object = KEEP  # () is one class
    set_images: Sequence[ImageEntry] = ()
    drop_images: Iterable[tuple[str, int]] = ()
    set_masks: Sequence[MaskEntry] = ()
    drop_masks: Iterable[tuple[str, int]] = ()


def _roi_from_json(data) -> ROI | None:
    return ROI(data["min"], data["max"]) if data else None


def _camera_from_row(row: CameraRow) -> Camera:
    try:
        return Camera(name=row.name, K=row.K, R=row.R, t=row.t, width=row.width, height=row.height, dist=row.dist)
    except CalibrationError as exc:  # a row from before the names rule (docs/security/names.md)
        raise Conflict(f"camera {exc.camera!r} of this manifest was stored before camera names were checked and "
                       f"is refused now: field {exc.field!r}: {exc.problem}") from None


def _camera_columns(position: int, c: Camera) -> dict:
    return {"position": position, "name": c.name, "width": c.width, "height": c.height,
            "K": c.K.tolist(), "dist": c.dist.tolist(), "R": c.R.tolist(), "t": c.t.tolist()}


def _image_columns(i: ImageEntry) -> dict:
    return {"camera": i.camera, "frame": i.frame, "blob_sha256": i.sha256, "thumbnail_sha256": i.thumbnail_sha256,
            "width": i.width, "height": i.height}


def _mask_columns(m: MaskEntry) -> dict:
    return {"camera": m.camera, "frame": m.frame, "blob_sha256": m.sha256, "pixels": m.pixels, "source": m.source,
            "ignore_sha256": m.ignore_sha256, "ignore_pixels": m.ignore_pixels}


def in_version(model, rig_id: int, version: int):
    """The rows of ``model`` (cameras, images, masks) that belong to the rig's ``version``."""
    return (model.rig_id == rig_id, model.from_version <= version,
            or_(model.to_version.is_(None), model.to_version > version))


@dataclass
class _Rows:
    """A version's entry rows, for a change to tell what it keeps, closes and inserts."""

    cameras: list[CameraRow]
    images: list[ImageRow]
    masks: list[MaskRow]


ID_BATCH = 500


def _unique_violation(exc: IntegrityError) -> bool:
    """Whether the commit lost a race (another version took the row's unique key), on SQLite or
    Postgres (SQLSTATE 23505), as opposed to breaking another rule of the schema."""
    return getattr(exc.orig, "sqlstate", None) == "23505" or "UNIQUE constraint failed" in str(exc.orig)


class RigStore:
    def __init__(self, db: Database, blobs: BlobStore):
        self.db = db
        self.blobs = blobs

    # ---------------------------------------------------------------- lookups
    @staticmethod
    def _rig_row(session: Session, rig: int | str) -> RigRow:
        # ASCII digits only ('²'.isdigit() is True and int('²') raises), and never int() of more
        # digits than an id has (5,000 digits raise): the API refuses those first (422,
        # server/api/schemas/bounds.py); here they name no rig. An id past the column's range
        # names no rig either (SQLite would overflow, Postgres refuse).
        if isinstance(rig, str) and rig.isascii() and rig.isdigit():
            digits = rig.lstrip("0") or "0"
            rig_id = int(digits) if len(digits) <= 10 else None
        else:
            rig_id = rig if isinstance(rig, int) else None
        if rig_id is not None:
            row = session.get(RigRow, rig_id) if 0 <= rig_id <= 2**31 - 1 else None
        else:
            row = session.scalars(select(RigRow).where(RigRow.name == rig)).one_or_none()
        if row is None:
            raise NotFound(f"rig {rig!r} not found")
        return row

    @staticmethod
    def _head(session: Session, rig_id: int) -> RigManifest:
        return session.scalars(select(RigManifest).where(RigManifest.rig_id == rig_id)
                               .order_by(RigManifest.version.desc()).limit(1)).one()

    def _summary(self, session: Session, row: RigRow) -> RigSummary:
        head = self._head(session, row.id)
        cameras = session.scalar(select(func.count()).select_from(CameraRow)
                                 .where(*in_version(CameraRow, row.id, head.version)))
        images, frames = session.execute(select(func.count(), func.count(ImageRow.frame.distinct()))
                                         .where(*in_version(ImageRow, row.id, head.version))).one()
        masks = session.scalar(select(func.count()).select_from(MaskRow)
                               .where(*in_version(MaskRow, row.id, head.version)))
        return RigSummary(row.id, row.name, row.created_at, row.updated_at, head.version, head.hash,
                          _roi_from_json(head.roi), cameras, frames, images, masks, tuple(head.classes or ()))

    @staticmethod
    def _rows(session: Session, head: RigManifest) -> _Rows:
        return _Rows(
            session.scalars(select(CameraRow).where(*in_version(CameraRow, head.rig_id, head.version))
                            .order_by(CameraRow.position)).all(),
            session.scalars(select(ImageRow).where(*in_version(ImageRow, head.rig_id, head.version))
                            .order_by(ImageRow.frame, ImageRow.camera)).all(),
            session.scalars(select(MaskRow).where(*in_version(MaskRow, head.rig_id, head.version))
                            .order_by(MaskRow.frame, MaskRow.camera)).all())

    @classmethod
    def _load_manifest(cls, session: Session, head: RigManifest, rows: _Rows | None = None) -> Manifest:
        rows = rows or cls._rows(session, head)
        return Manifest(
            head.id, head.rig_id, head.version, head.hash, _roi_from_json(head.roi),
            tuple(_camera_from_row(c) for c in rows.cameras),
            tuple(ImageEntry(i.camera, i.frame, i.blob_sha256, i.thumbnail_sha256, i.width, i.height)
                  for i in rows.images),
            tuple(MaskEntry(m.camera, m.frame, m.blob_sha256, m.pixels, m.source, m.ignore_sha256, m.ignore_pixels)
                  for m in rows.masks),
            head.change, head.created_at, tuple(head.classes or ()))

    def list(self) -> list[RigSummary]:
        with self.db.read() as s:
            return [self._summary(s, row) for row in s.scalars(select(RigRow).order_by(RigRow.id)).all()]

    def get(self, rig: int | str) -> RigSummary:
        with self.db.read() as s:
            return self._summary(s, self._rig_row(s, rig))

    def manifest(self, rig: int | str, version: int | None = None) -> Manifest:
        """The rig's latest manifest, or the given version."""
        with self.db.read() as s:
            row = self._rig_row(s, rig)
            if version is None:
                head = self._head(s, row.id)
            else:
                head = s.scalars(select(RigManifest).where(RigManifest.rig_id == row.id,
                                                           RigManifest.version == version)).one_or_none()
                if head is None:
                    raise NotFound(f"rig {rig!r} has no manifest version {version}")
            return self._load_manifest(s, head)

    def versions(self, rig: int | str) -> list[tuple[int, str, str, object]]:
        """Every manifest of the rig, oldest first: (version, hash, change, created_at)."""
        with self.db.read() as s:
            row = self._rig_row(s, rig)
            return [tuple(r) for r in s.execute(
                select(RigManifest.version, RigManifest.hash, RigManifest.change, RigManifest.created_at)
                .where(RigManifest.rig_id == row.id).order_by(RigManifest.version))]

    def manifest_by_hash(self, digest: str) -> Manifest:
        with self.db.read() as s:
            head = s.scalars(select(RigManifest).where(RigManifest.hash == digest)
                             .order_by(RigManifest.id.desc()).limit(1)).one_or_none()
            if head is None:
                raise NotFound(f"manifest {digest!r} not found")
            return self._load_manifest(s, head)

    def blob_media_type(self, sha256: str) -> str | None:
        """The media type of a stored blob, or None when no row names it."""
        with self.db.read() as s:
            return s.scalar(select(Blob.media_type).where(Blob.sha256 == sha256))

    def runs_using(self, rig_id: int) -> list[RunRef]:
        with self.db.read() as s:
            return self._runs_using(s, rig_id)

    @staticmethod
    def _runs_using(s: Session, rig_id: int) -> list[RunRef]:
        rows = s.execute(select(Run.id, Run.state, Run.comparison_id).where(Run.rig_id == rig_id)
                         .order_by(Run.id)).all()
        return [RunRef(*r) for r in rows]

    # ---------------------------------------------------------------- writes
    def create(self, name: str, roi: ROI | None = None, classes: tuple[str, ...] = ()) -> RigSummary:
        try:
            with self.db.write() as s:
                now = utcnow()
                row = RigRow(name=name, created_at=now, updated_at=now)
                s.add(row)
                s.flush()
                s.add(RigManifest(rig_id=row.id, version=1, hash=manifest_hash((), roi, (), (), classes),
                                  roi=roi.to_dict() if roi else None, change="created", created_at=now,
                                  classes=list(classes) or None))
                s.flush()
                return self._summary(s, row)
        except IntegrityError:
            raise Conflict(f"name: a rig named {name!r} exists") from None

    def rename(self, rig: int | str, name: str) -> RigSummary:
        try:
            with self.db.write() as s:
                row = self._rig_row(s, rig)
                row.name, row.updated_at = name, utcnow()
                s.flush()
                return self._summary(s, row)
        except IntegrityError:
            raise Conflict(f"name: a rig named {name!r} exists") from None

    def delete(self, rig: int | str) -> None:
        with self.db.write() as s:
            row = self._rig_row(s, rig)
            runs = self._runs_using(s, row.id)
            if runs:
                raise Conflict({"message": f"rig {row.name!r} is used by {len(runs)} run(s); delete is refused",
                                "runs": [r.id for r in runs]})
            # Every version's entries; their blobs stay until the collector finds nothing naming them
            # (server/store/blob_gc.py).
            for model in (MaskRow, ImageRow, CameraRow):
                s.execute(delete(model).where(model.rig_id == row.id))
            s.delete(row)

    def commit(self, rig: int | str, base_version: int, change: ManifestChange,
               staged: Sequence[StagedBlob] = ()) -> Manifest:
        """Write the manifest ``base_version`` + ``change`` as the rig's next version.

        ``base_version`` is the version the caller validated against; if another change landed
        since, this raises Conflict and writes nothing. ``staged`` blobs are published with the
        transaction (and removed again if it fails). A change that leaves the content as it was
        returns the base manifest and writes no version.
        """
        with self.blobs.publishing(staged):
            try:
                with self.db.write() as s:
                    return self._commit(s, rig, base_version, change, staged)
            except IntegrityError as exc:
                if not _unique_violation(exc):  # a broken rule (a check constraint) is a bug, never a race to retry
                    raise
                raise ManifestRace(f"rig {rig!r} changed while this request was handled; retry ({exc.orig})") from None

    def _commit(self, s: Session, rig, base_version: int, change: ManifestChange, staged) -> Manifest:
        row = self._rig_row(s, rig)
        head = self._head(s, row.id)
        if head.version != base_version:
            raise ManifestRace(f"rig {row.name!r} changed while this request was handled (version {head.version}, "
                               f"expected {base_version}); retry")
        rows = self._rows(s, head)
        base = self._load_manifest(s, head, rows)
        cameras = tuple(change.cameras) if change.cameras is not None else base.cameras
        roi = base.roi if change.roi is KEEP else change.roi
        classes = base.classes if change.classes is KEEP else tuple(change.classes)
        names = {c.name for c in cameras}
        images = {(i.camera, i.frame): i for i in base.images}
        for key in change.drop_images:
            images.pop(tuple(key), None)
        images.update({(i.camera, i.frame): i for i in change.set_images})
        masks = {(m.camera, m.frame): m for m in base.masks}
        for key in change.drop_masks:
            masks.pop(tuple(key), None)
        masks.update({(m.camera, m.frame): m for m in change.set_masks})
        # Rows of cameras that left the calibration cannot stay (their camera row is gone).
        images = {k: v for k, v in images.items() if k[0] in names}
        masks = {k: v for k, v in masks.items() if k[0] in names}
        digest = manifest_hash(cameras, roi, images.values(), masks.values(), classes)
        if digest == base.hash:
            return base
        now = utcnow()
        record_blobs(s, staged)
        version = head.version + 1
        # The new version's row first: a concurrent change of the same version collides here,
        # before it touches any entry.
        new = RigManifest(rig_id=row.id, version=version, hash=digest,
                          roi=roi.to_dict() if roi is not None else None, change=change.description[:255],
                          created_at=now, classes=list(classes) or None)
        s.add(new)
        s.flush()
        wanted_cameras = {c.name: _camera_columns(k, c) for k, c in enumerate(cameras)}
        self._carry(s, CameraRow, row.id, version, {r.name: r for r in rows.cameras}, wanted_cameras)
        self._carry(s, ImageRow, row.id, version, {(r.camera, r.frame): r for r in rows.images},
                    {k: _image_columns(v) for k, v in images.items()})
        self._carry(s, MaskRow, row.id, version, {(r.camera, r.frame): r for r in rows.masks},
                    {k: _mask_columns(v) for k, v in masks.items()})
        s.execute(update(RigRow).where(RigRow.id == row.id).values(updated_at=now))
        return self._load_manifest(s, new)

    @staticmethod
    def _carry(s: Session, model, rig_id: int, version: int, current: dict, wanted: dict) -> None:
        """Version ``version``'s rows of ``model``: a current row whose columns are wanted as they
        are stays (shared); the others are closed at ``version``; wanted entries no current row
        holds are inserted from ``version`` on."""
        def same(row, columns: dict) -> bool:
            return all(getattr(row, name) == value for name, value in columns.items())

        closed = [r.id for key, r in current.items() if key not in wanted or not same(r, wanted[key])]
        inserted = [{"rig_id": rig_id, "from_version": version, "to_version": None, **columns}
                    for key, columns in wanted.items() if key not in current or not same(current[key], columns)]
        for start in range(0, len(closed), ID_BATCH):
            s.execute(update(model).where(model.id.in_(closed[start:start + ID_BATCH])).values(to_version=version)
                      .execution_options(synchronize_session=False))
        if inserted:
            s.execute(model.__table__.insert(), inserted)
