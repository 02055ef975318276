""""A request that fails changes nothing": every table's rows and every blob file, compared."""
from __future__ import annotations

import hashlib
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import select


def store_snapshot(services) -> dict:
    """Every row of every table (sorted), and every file under the data folder's blobs/ with its hash."""
    from crossview.server.store.models import Base

    tables = {}
    with services.db.read() as s:
        for table in Base.metadata.sorted_tables:
            rows = s.execute(select(table)).all()
            tables[table.name] = sorted((tuple(r) for r in rows), key=repr)
    root = Path(services.blobs.root)
    files = {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
             for p in sorted(root.rglob("*")) if p.is_file()}
    return {"tables": tables, "blob_files": files}


@contextmanager
def unchanged(services):
    """Assert the block leaves the store exactly as it found it (rows and blob files)."""
    before = store_snapshot(services)
    yield before
    after = store_snapshot(services)
    for name in before["tables"]:
        assert after["tables"][name] == before["tables"][name], f"table {name} changed"
    assert after["blob_files"] == before["blob_files"], "blob files changed"
