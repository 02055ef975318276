"""Helpers shared by the stores."""
from __future__ import annotations

from typing import Iterable

from sqlalchemy import insert
from sqlalchemy.orm import Session

from server.blobs import StagedBlob
from server.models import Blob, utcnow


def insert_ignoring_duplicates(session: Session, model, rows: list[dict]) -> None:
    """INSERT rows, skipping those whose key exists (SQLite OR IGNORE, Postgres ON CONFLICT DO NOTHING)."""
    if not rows:
        return
    dialect = session.get_bind().dialect.name
    if dialect == "postgresql":
        from sqlalchemy.dialects.postgresql import insert as pg_insert

        session.execute(pg_insert(model).on_conflict_do_nothing(), rows)
    elif dialect == "sqlite":
        session.execute(insert(model).prefix_with("OR IGNORE"), rows)
    else:  # pragma: no cover - only SQLite and Postgres are supported
        raise NotImplementedError(dialect)


def record_blobs(session: Session, staged: Iterable[StagedBlob]) -> None:
    now = utcnow()
    rows = {b.sha256: {"sha256": b.sha256, "size": b.size, "media_type": b.media_type, "created_at": now}
            for b in staged}
    insert_ignoring_duplicates(session, Blob, list(rows.values()))
