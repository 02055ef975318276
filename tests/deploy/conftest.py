"""Fixtures of the deployment tests: the service tests' databases (SQLite and Postgres), settings and synthetic rig."""
from __future__ import annotations

from tests.server.conftest import (  # noqa: F401  (fixtures, found by pytest by name)
    database_url, migrated_postgres, migrated_sqlite, postgres_admin_url, settings, synth_folder,
)
