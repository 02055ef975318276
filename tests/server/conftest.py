"""Fixtures of the service tests: a fresh database per test (at head, or empty), on SQLite and on
Postgres; the service opened on it; a real uvicorn on loopback in a thread (``api``) or as a
process (``serve_process``)."""
from __future__ import annotations

import os
import signal
import socket
import sqlite3
import threading
import time
from contextlib import closing, contextmanager
from pathlib import Path

import httpx
import pytest

from tests.server import postgres
from tests.support import servers

BACKENDS = ["sqlite", "postgres"]


@pytest.fixture(scope="session")
def postgres_admin_url():
    """An admin URL of a Postgres server for this test session, or a skip saying why there is none."""
    given = os.environ.get("CROSSVIEW_TEST_POSTGRES_URL")
    if given:
        try:
            postgres.check_reachable(given)
        except postgres.PostgresUnavailable as exc:
            pytest.fail(f"CROSSVIEW_TEST_POSTGRES_URL is set but unusable: {exc}")
        yield given
        return
    try:
        cluster = postgres.throwaway_cluster()
        url = cluster.__enter__()
    except postgres.PostgresUnavailable as exc:
        if os.environ.get("CI"):
            pytest.fail(f"CI must run the Postgres tests, and no Postgres could be started: {exc}")
        pytest.skip(f"Postgres tests need CROSSVIEW_TEST_POSTGRES_URL or initdb/pg_ctl: {exc}")
    try:
        yield url
    finally:
        cluster.__exit__(None, None, None)


@pytest.fixture(scope="session")
def migrated_sqlite(tmp_path_factory) -> Path:
    """A SQLite file migrated to head, once per test session (per xdist worker)."""
    from crossview.server.store.db import upgrade

    path = tmp_path_factory.mktemp("migrated") / "crossview.db"
    upgrade(f"sqlite:///{path}")
    return path


@pytest.fixture(scope="session")
def migrated_postgres(postgres_admin_url):
    """The name of a database on the test Postgres migrated to head, once per test session."""
    with postgres.migrated_template(postgres_admin_url) as name:
        yield name


@pytest.fixture(params=BACKENDS)
def database_url(request, tmp_path):
    """A fresh database of this test's own: a temporary SQLite file, or a new database on the test
    Postgres. It holds the schema at head, copied from a database migrated once per session
    (running every migration per test cost 0.2-1.2 s of each); a test marked ``empty_database``
    (migrations, a server's first start) gets an empty one instead."""
    empty = request.node.get_closest_marker("empty_database") is not None
    if request.param == "sqlite":
        path = tmp_path / "crossview.db"
        if not empty:
            copy_sqlite(request.getfixturevalue("migrated_sqlite"), path)
        yield f"sqlite:///{path}"
        return
    admin = request.getfixturevalue("postgres_admin_url")
    template = None if empty else request.getfixturevalue("migrated_postgres")
    with postgres.fresh_database(admin, template) as url:
        yield url


def sqlite_only(why: str):
    """A test of ``database_url`` (or of a fixture on it: ``settings``, ``services``, ``api``) on
    SQLite alone, where the rule it holds lives in a process, not in the store: what a worker does
    on SIGTERM or SIGKILL, how it retries a restarted server. ``why`` says which rule that is and
    which test holds the store's side of it on Postgres. Every store rule (claims, leases,
    releases, attempts, transactions, the collector, concurrent servers) keeps its Postgres test:
    docs/benchmarks.md "Test suite time". The mark overrides the fixture's ``BACKENDS`` (pytest's
    direct parametrization of a fixture), so the test's id stays ``[sqlite]``."""
    assert why.strip(), "say why one backend suffices"
    return pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)


def copy_sqlite(source: Path, target: Path) -> None:
    """``source`` copied to ``target`` through SQLite's backup API (a consistent copy whatever its WAL holds)."""
    with closing(sqlite3.connect(source)) as src, closing(sqlite3.connect(target)) as dst:
        src.backup(dst)


@pytest.fixture
def settings(database_url, tmp_path):
    from crossview.server.core.settings import Settings

    return Settings(data_dir=tmp_path / "data", database_url=database_url)


@pytest.fixture
def services(settings):
    from crossview.server.services.container import Services

    opened = Services.open(settings)
    try:
        yield opened
    finally:
        opened.close()


class ThreadedServer:
    """uvicorn serving ``app`` on a loopback port from a background thread."""

    def __init__(self, app):
        import uvicorn

        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        self.server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on"))
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True)

    def __enter__(self) -> "ThreadedServer":
        self.thread.start()
        deadline = time.monotonic() + 60
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.01)
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=30)
        self.sock.close()


class Api:
    """A client of a served app, with the app's services at hand to look at the store directly."""

    def __init__(self, server: ThreadedServer, app):
        self.server = server
        self.app = app
        self.client = httpx.Client(base_url=server.url, timeout=60)

    @property
    def services(self):
        return self.app.state.services

    def __getattr__(self, name):  # get, post, patch, delete, request, stream ...
        return getattr(self.client, name)


@contextmanager
def serving(settings, **updates):
    """The app for ``settings``, with ``updates`` to its fields (e.g. a short lease), on a loopback
    port (a thread); yields an :class:`Api`."""
    from crossview.server.api.app import create_app

    app = create_app(settings.model_copy(update=updates) if updates else settings)
    with ThreadedServer(app) as server:
        client = Api(server, app)
        try:
            yield client
        finally:
            client.client.close()


@pytest.fixture
def api(settings):
    with serving(settings) as client:
        yield client


@pytest.fixture(scope="session")
def synth_folder(tmp_path_factory):
    """A small synthetic rig folder (4 cameras, 2 frames, 64x48), written once per test session."""
    from tests.server.rigdata import write_synth_rig

    return write_synth_rig(tmp_path_factory.mktemp("synth") / "rig")


def serve_process(settings, *args: str, env: dict | None = None, timeout: float = 60, prefix: tuple[str, ...] = (),
                  stop: int = signal.SIGTERM):
    """``crossview serve`` on ``settings`` as a real process on a free loopback port: a context
    manager that yields its base URL (tests/support/servers.py). ``prefix`` runs it under another
    command (``unshare``, tests/security/test_local_worker_tokens.py), which is sent ``stop`` at the end."""
    return servers.serve_process(settings.data_dir, settings.resolved_database_url, *args, env=env, timeout=timeout,
                                 prefix=prefix, stop=stop)
