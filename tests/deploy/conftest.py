"""Fixtures of the deployment tests: the service tests' databases (SQLite and Postgres), settings and synthetic rig."""
from __future__ import annotations

from tests.server.conftest import database_url, postgres_admin_url, settings, synth_folder  # noqa: F401
