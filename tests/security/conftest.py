"""Fixtures of the security tests (issue 20; docs/security.md): each rule is sent as a hostile
request to a real server, on SQLite and on Postgres, and asserts the answer and the store.

The fixtures are the service tests' own (tests/server/conftest.py): ``database_url`` and
``settings`` are parametrized over both backends, ``api`` serves the app from a thread,
``serve_process`` runs ``crossview serve`` as a real process.
"""
from __future__ import annotations

from tests.server.conftest import (  # noqa: F401  (fixtures, found by pytest by name)
    api, database_url, migrated_postgres, migrated_sqlite, postgres_admin_url, services, settings, synth_folder,
)
from tests.server.conftest import serve_process  # noqa: F401
