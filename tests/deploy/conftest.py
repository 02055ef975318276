"""Fixtures of the deployment tests: the service tests' databases (SQLite and Postgres)."""
from tests.server.conftest import database_url, postgres_admin_url  # noqa: F401
