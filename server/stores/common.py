"""Helpers shared by the stores."""
from __future__ import annotations

from typing import Iterable

from sqlalchemy import insert
from sqlalchemy.orm import Session

from server.blobs import StagedBlob
from server.models import Blob, utcnow


def insert_ignoring_duplicates(session: Session, model, rows: list[dict]) -> int:
    """INSERT rows, skipping those whose key exists (SQLite OR IGNORE, Postgres ON CONFLICT DO NOTHING);
    returns how many were inserted. The count comes from ``RETURNING`` (one row back per row
    inserted, none per row skipped), not from the cursor's rowcount, which an executemany may
    report as -1 or per batch depending on the driver; nor from counting the table before and
    after, a scan that grows with the table."""
    if not rows:
        return 0
    table = model.__table__
    dialect = session.get_bind().dialect.name
    if dialect == "postgresql":
        from sqlalchemy.dialects.postgresql import insert as pg_insert

        statement = pg_insert(table).on_conflict_do_nothing()
    elif dialect == "sqlite":
        statement = insert(table).prefix_with("OR IGNORE")
    else:  # pragma: no cover - only SQLite and Postgres are supported
        raise NotImplementedError(dialect)
    key = next(iter(table.primary_key.columns))
    return len(session.execute(statement.returning(key), rows).all())


def record_blobs(session: Session, staged: Iterable[StagedBlob]) -> None:
    now = utcnow()
    rows = {b.sha256: {"sha256": b.sha256, "size": b.size, "media_type": b.media_type, "created_at": now}
            for b in staged}
    insert_ignoring_duplicates(session, Blob, list(rows.values()))
