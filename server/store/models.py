"""SQLAlchemy models: every table of the service and of the workers (docs/service.md, "Tables").

A rig is versioned: each change writes a new ``rig_manifests`` row (version n+1, content hash).
Its ``cameras``, ``images`` and ``masks`` rows are shared by the versions they belong to: each row
holds one entry of the rig for the versions ``from_version <= v < to_version`` (``to_version``
null while it is in the latest), so a change inserts rows for what it adds or alters and closes
the rows it drops or alters; a manifest never changes once written and a run that names one
trains on exactly it. Blobs (images, masks, checkpoints, recording chunks) live on disk by
sha256; ``blobs`` holds one row per file.
Constraint names follow ``NAMING`` so that migrations can address them on every backend.
"""
from __future__ import annotations

from datetime import datetime, timezone

from sqlalchemy import (JSON, BigInteger, CheckConstraint, DateTime, Float, ForeignKey,
                        Index, Integer, MetaData, String, Text, UniqueConstraint)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column
from sqlalchemy.types import TypeDecorator

from crossview.server.core.run_states import INITIAL, STATES

NAMING = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_N_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

CHECK_STATES = ("queued", "running", "done", "failed")
TOKEN_ROLES = ("user", "worker")
SHA256 = String(64)
NAME = String(100)


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class UTCDateTime(TypeDecorator):
    """A timestamp that comes back timezone-aware (UTC) from SQLite too, which stores it naive."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value, dialect):
        if value is not None and value.tzinfo is not None:
            value = value.astimezone(timezone.utc)
            if dialect.name == "sqlite":
                value = value.replace(tzinfo=None)
        return value

    def process_result_value(self, value, dialect):
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=timezone.utc)
        return value


def _in(column: str, values: tuple[str, ...]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)


class Blob(Base):
    """One content-addressed file under ``<data dir>/blobs/``."""

    __tablename__ = "blobs"
    sha256: Mapped[str] = mapped_column(SHA256, primary_key=True)
    size: Mapped[int] = mapped_column(BigInteger)
    media_type: Mapped[str] = mapped_column(String(100))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    # The last time a write recorded it (server/store/common.py): the garbage collector
    # (server/store/blob_gc.py) leaves a blob recorded within its grace period.
    recorded_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    __table_args__ = (CheckConstraint("size >= 0", name="size"),)


class Token(Base):
    """A bearer token; only its sha256 is kept. ``worker`` tokens reach the worker endpoints only."""

    __tablename__ = "tokens"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(NAME, unique=True)
    role: Mapped[str] = mapped_column(String(16))
    token_hash: Mapped[str] = mapped_column(SHA256, unique=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    last_used_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    revoked_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    __table_args__ = (CheckConstraint(_in("role", TOKEN_ROLES), name="role"),)


class ServerFlag(Base):
    """A fact about this database that outlives every server process: ``tokens_required`` (set when
    a token is first created, or a server first started with --require-tokens or on a non-loopback
    address; never unset) makes every later start require tokens (server/services/access.py)."""

    __tablename__ = "server_flags"
    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    value: Mapped[str] = mapped_column(String(255))
    set_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class Worker(Base):
    """A worker process as it registered (issue "Workers")."""

    __tablename__ = "workers"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(NAME)
    host: Mapped[str] = mapped_column(String(255), default="")
    device: Mapped[str] = mapped_column(String(100), default="")
    torch_version: Mapped[str] = mapped_column(String(100), default="")
    token_id: Mapped[int | None] = mapped_column(ForeignKey("tokens.id", ondelete="SET NULL"), index=True)
    registered_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    last_seen_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class Rig(Base):
    """A rig's identity; its content is in its latest manifest."""

    __tablename__ = "rigs"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(NAME, unique=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class RigManifest(Base):
    """One version of a rig: ROI here, cameras, images and masks in their tables. Never updated."""

    __tablename__ = "rig_manifests"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    rig_id: Mapped[int] = mapped_column(ForeignKey("rigs.id", ondelete="CASCADE"))
    version: Mapped[int] = mapped_column(Integer)
    # sha256 of the manifest's canonical JSON (server/core/manifest.py): same content, same hash.
    hash: Mapped[str] = mapped_column(SHA256, index=True)
    roi: Mapped[dict | None] = mapped_column(JSON)
    # The rig's subject class names (issue 25), null for one class: its mask blobs are then class maps.
    classes: Mapped[list | None] = mapped_column(JSON)
    change: Mapped[str] = mapped_column(String(255), default="")
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    __table_args__ = (UniqueConstraint("rig_id", "version"), CheckConstraint("version >= 1", name="version"))


# A mask's ignore blob and its pixel count come together: both null, or a blob and a count > 0.
IGNORE_CHECK = ("(ignore_sha256 IS NULL AND ignore_pixels IS NULL) OR "
                "(ignore_sha256 IS NOT NULL AND ignore_pixels > 0)")


def _versions(table: str) -> tuple:
    """The version range of an entry row: from_version <= v < to_version (null: still in the latest)."""
    return (CheckConstraint("from_version >= 1", name="from_version"),
            CheckConstraint("to_version IS NULL OR to_version > from_version", name="to_version"),
            Index(f"ix_{table}_rig_id_to_version", "rig_id", "to_version"))


class Camera(Base):
    """A camera of a rig, as calibrated (distortion kept: images are undistorted on use), for the
    rig's versions from_version <= v < to_version."""

    __tablename__ = "cameras"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    rig_id: Mapped[int] = mapped_column(ForeignKey("rigs.id", ondelete="CASCADE"))
    from_version: Mapped[int] = mapped_column(Integer)
    to_version: Mapped[int | None] = mapped_column(Integer)
    position: Mapped[int] = mapped_column(Integer)
    name: Mapped[str] = mapped_column(NAME)
    width: Mapped[int] = mapped_column(Integer)
    height: Mapped[int] = mapped_column(Integer)
    K: Mapped[list] = mapped_column(JSON)
    dist: Mapped[list] = mapped_column(JSON)
    R: Mapped[list] = mapped_column(JSON)
    t: Mapped[list] = mapped_column(JSON)
    __table_args__ = (UniqueConstraint("rig_id", "name", "from_version"), *_versions("cameras"))


class Image(Base):
    """The image of one camera at one frame index, for the rig's versions from_version <= v < to_version."""

    __tablename__ = "images"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    rig_id: Mapped[int] = mapped_column(ForeignKey("rigs.id", ondelete="CASCADE"))
    from_version: Mapped[int] = mapped_column(Integer)
    to_version: Mapped[int | None] = mapped_column(Integer)
    camera: Mapped[str] = mapped_column(NAME)
    frame: Mapped[int] = mapped_column(Integer)
    blob_sha256: Mapped[str] = mapped_column(ForeignKey("blobs.sha256", ondelete="RESTRICT"), index=True)
    thumbnail_sha256: Mapped[str] = mapped_column(ForeignKey("blobs.sha256", ondelete="RESTRICT"), index=True)
    width: Mapped[int] = mapped_column(Integer)
    height: Mapped[int] = mapped_column(Integer)
    __table_args__ = (
        UniqueConstraint("rig_id", "camera", "frame", "from_version"),
        CheckConstraint("frame >= 0", name="frame"),
        *_versions("images"),
    )


MASK_SOURCES = ("png", "coco", "cvat", "labelstudio")  # migration 0005 widened it from png, coco


class Mask(Base):
    """The mask of one camera at one frame index (stored as a 0/255 PNG), for the rig's versions
    from_version <= v < to_version. ``ignore_sha256``: the view's ignored pixels (a 0/255 PNG
    beside the mask, 255 = no loss or metric counts the pixel; docs/service.md "Ignored
    pixels"), null when every pixel counts; ``ignore_pixels`` their count."""

    __tablename__ = "masks"
    # Where a mask came from: a PNG, or a labeling tool's export (crossview.masks.readers).
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    rig_id: Mapped[int] = mapped_column(ForeignKey("rigs.id", ondelete="CASCADE"))
    from_version: Mapped[int] = mapped_column(Integer)
    to_version: Mapped[int | None] = mapped_column(Integer)
    camera: Mapped[str] = mapped_column(NAME)
    frame: Mapped[int] = mapped_column(Integer)
    blob_sha256: Mapped[str] = mapped_column(ForeignKey("blobs.sha256", ondelete="RESTRICT"), index=True)
    pixels: Mapped[int] = mapped_column(Integer)
    source: Mapped[str] = mapped_column(String(16))
    ignore_sha256: Mapped[str | None] = mapped_column(ForeignKey("blobs.sha256", ondelete="RESTRICT"), index=True)
    ignore_pixels: Mapped[int | None] = mapped_column(Integer)
    __table_args__ = (
        UniqueConstraint("rig_id", "camera", "frame", "from_version"),
        CheckConstraint("frame >= 0", name="frame"),
        CheckConstraint(_in("source", MASK_SOURCES), name="source"),
        CheckConstraint(IGNORE_CHECK, name="ignore"),
        *_versions("masks"),
    )


class CheckResult(Base):
    """The library's calibration-and-mask check of one manifest and frame, computed in the background."""

    __tablename__ = "check_results"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    manifest_id: Mapped[int] = mapped_column(ForeignKey("rig_manifests.id", ondelete="CASCADE"))
    frame: Mapped[int] = mapped_column(Integer)
    state: Mapped[str] = mapped_column(String(16))
    done: Mapped[int] = mapped_column(Integer, default=0)
    total: Mapped[int] = mapped_column(Integer, default=0)
    result: Mapped[dict | None] = mapped_column(JSON)
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    __table_args__ = (UniqueConstraint("manifest_id", "frame"), CheckConstraint(_in("state", CHECK_STATES), name="state"))


class Comparison(Base):
    """A grid of runs (methods x labeled views) over one manifest: the paper's Table 1."""

    __tablename__ = "comparisons"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    rig_id: Mapped[int] = mapped_column(ForeignKey("rigs.id", ondelete="RESTRICT"), index=True)
    manifest_id: Mapped[int] = mapped_column(ForeignKey("rig_manifests.id", ondelete="RESTRICT"), index=True)
    name: Mapped[str] = mapped_column(String(255), default="")
    base_spec: Mapped[dict] = mapped_column(JSON)
    methods: Mapped[list] = mapped_column(JSON)
    labeled: Mapped[list] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class Run(Base):
    """One training job. ``state`` moves only by conditional updates (server/store/runs.py, move_run),
    along the moves of server/core/run_states.py."""

    __tablename__ = "runs"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    comparison_id: Mapped[int | None] = mapped_column(ForeignKey("comparisons.id", ondelete="RESTRICT"), index=True)
    rig_id: Mapped[int] = mapped_column(ForeignKey("rigs.id", ondelete="RESTRICT"), index=True)
    manifest_id: Mapped[int] = mapped_column(ForeignKey("rig_manifests.id", ondelete="RESTRICT"), index=True)
    manifest_hash: Mapped[str] = mapped_column(SHA256)
    spec: Mapped[dict] = mapped_column(JSON)
    method: Mapped[str] = mapped_column(String(16))
    labeled_cameras: Mapped[list] = mapped_column(JSON)
    state: Mapped[str] = mapped_column(String(16), default=INITIAL.value)
    attempt: Mapped[int] = mapped_column(Integer, default=0)
    # Attempts whose lease lapsed since the run was queued or retried (server/core/run_states.py).
    lost_attempts: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    lease_owner: Mapped[int | None] = mapped_column(ForeignKey("workers.id", ondelete="SET NULL"), index=True)
    lease_expires_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    error: Mapped[str | None] = mapped_column(Text)
    result: Mapped[dict | None] = mapped_column(JSON)
    log_tail: Mapped[str] = mapped_column(Text, default="")
    __table_args__ = (
        # The states of server/core/run_states.py; a new state needs a migration of ck_runs_state too.
        CheckConstraint(_in("state", STATES), name="state"),
        CheckConstraint("attempt >= 0", name="attempt"),
        CheckConstraint("lost_attempts >= 0", name="lost_attempts"),
        # The queue: the oldest queued run first; also lapsed leases of running runs.
        Index("ix_runs_state_id", "state", "id"),
    )


class RunClaim(Base):
    """The claim log: one row per time a worker took a run (attempt n), and how that attempt ended."""

    __tablename__ = "run_claims"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    worker_id: Mapped[int | None] = mapped_column(ForeignKey("workers.id", ondelete="SET NULL"), index=True)
    attempt: Mapped[int] = mapped_column(Integer)
    claimed_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    ended_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    outcome: Mapped[str | None] = mapped_column(String(32))
    __table_args__ = (UniqueConstraint("run_id", "attempt"),)


class MetricPoint(Base):
    """One scalar of a run at one iteration; the key makes metric batches idempotent."""

    __tablename__ = "metric_points"
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    name: Mapped[str] = mapped_column(NAME, primary_key=True)
    iteration: Mapped[int] = mapped_column(Integer, primary_key=True)
    value: Mapped[float] = mapped_column(Float)


class RecordingChunk(Base):
    """A piece of a run's .rrd: segment = the attempt that wrote it, offset within that segment."""

    __tablename__ = "recording_chunks"
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    segment: Mapped[int] = mapped_column(Integer, primary_key=True)
    offset: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    size: Mapped[int] = mapped_column(BigInteger)
    blob_sha256: Mapped[str] = mapped_column(ForeignKey("blobs.sha256", ondelete="RESTRICT"), index=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    __table_args__ = (CheckConstraint("size > 0", name="size"), CheckConstraint('"offset" >= 0', name="offset"))


class Checkpoint(Base):
    """A training checkpoint a worker uploaded; the latest one resumes a run after a lapsed lease."""

    __tablename__ = "checkpoints"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    iteration: Mapped[int] = mapped_column(Integer)
    blob_sha256: Mapped[str] = mapped_column(ForeignKey("blobs.sha256", ondelete="RESTRICT"), index=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    __table_args__ = (UniqueConstraint("run_id", "iteration"),)
