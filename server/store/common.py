"""Helpers shared by the stores."""
from __future__ import annotations

from typing import Iterable

from sqlalchemy import ARRAY, bindparam, cast, func, insert, select
from sqlalchemy.orm import Session

from crossview.server.store.blobs import StagedBlob
from crossview.server.store.models import Blob, utcnow


def insert_ignoring_duplicates(session: Session, model, rows: list[dict]) -> int:
    """INSERT rows, skipping those whose key exists (SQLite OR IGNORE, Postgres ON CONFLICT DO
    NOTHING); returns how many were inserted. Not from an executemany's rowcount (-1 from
    psycopg 3 under SQLAlchemy, measured), nor from counting the table before and after (a
    scan that grows with it). Every row must name the same columns."""
    if not rows:
        return 0
    table = model.__table__
    dialect = session.get_bind().dialect.name
    if dialect == "postgresql":
        return _insert_unnested(session, table, rows)
    if dialect == "sqlite":
        # One row back per row inserted, none per row ignored, over every page SQLAlchemy sends.
        key = next(iter(table.primary_key.columns))
        return len(session.execute(insert(table).prefix_with("OR IGNORE").returning(key), rows).all())
    raise NotImplementedError(dialect)  # pragma: no cover - only SQLite and Postgres are supported


def _insert_unnested(session: Session, table, rows: list[dict]) -> int:
    """Postgres: one ``INSERT ... SELECT unnest(array), ... ON CONFLICT DO NOTHING`` with one array
    per column: one statement, one round trip and one plan, measured 2 to 3 times faster than an
    executemany of 1,000 rows; RETURNING gives one row per row inserted."""
    from sqlalchemy.dialects.postgresql import insert as pg_insert

    names = list(rows[0])
    columns = [cast(bindparam(f"{n}_values", [r[n] for r in rows], type_=ARRAY(table.c[n].type)),
                    ARRAY(table.c[n].type)) for n in names]
    statement = pg_insert(table).from_select(names, select(*[func.unnest(c) for c in columns]))
    key = next(iter(table.primary_key.columns))  # rowcount read -1 through the ORM session here
    return len(session.execute(statement.on_conflict_do_nothing().returning(key)).all())


def record_blobs(session: Session, staged: Iterable[StagedBlob]) -> None:
    """The ``blobs`` rows of what this transaction publishes: inserted, or their ``recorded_at``
    refreshed, so the garbage collector leaves them for its grace period (server/store/blob_gc.py).
    On Postgres the update also locks each row until the commit, so a collector deleting it waits
    and then finds it recorded; rows in sha256 order, so two writers lock them in one order."""
    now = utcnow()
    rows = {b.sha256: {"sha256": b.sha256, "size": b.size, "media_type": b.media_type, "created_at": now,
                       "recorded_at": now} for b in staged}
    if not rows:
        return
    dialect = session.get_bind().dialect.name
    if dialect == "postgresql":
        from sqlalchemy.dialects.postgresql import insert as upsert
    else:
        from sqlalchemy.dialects.sqlite import insert as upsert
    statement = upsert(Blob)
    session.execute(statement.on_conflict_do_update(index_elements=[Blob.sha256],
                                                    set_={"recorded_at": statement.excluded.recorded_at}),
                    [rows[sha] for sha in sorted(rows)])
