"""Fixtures of the worker tests: the service tests' databases (SQLite and Postgres) and servers,
a synthetic rig loaded through the API, runs queued on it, and real worker processes."""
from __future__ import annotations

import pytest

from tests.server.conftest import (api, database_url, migrated_postgres, migrated_sqlite,  # noqa: F401
                                   postgres_admin_url, services, settings, synth_folder)
from tests.worker.service import WorkerProcesses


@pytest.fixture
def workers(tmp_path):
    """Start ``crossview worker`` processes with ``workers.start(url, ...)``; all stopped at the end."""
    pool = WorkerProcesses(tmp_path / "workers")
    try:
        yield pool
    finally:
        pool.stop_all()
