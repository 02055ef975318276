"""A Postgres server for the tests: ``CROSSVIEW_TEST_POSTGRES_URL`` when set, else a throwaway
cluster started with the machine's own binaries (initdb and pg_ctl on a temporary folder and a
free port), stopped and deleted at the end of the test session.

initdb refuses to run as root; as root (CI here) the cluster is made and run as the
``postgres`` OS user through runuser, in a temporary folder that user owns.
"""
from __future__ import annotations

import os
import pwd
import shutil
import subprocess
import tempfile
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from tests.support.servers import free_port

BINDIR_CANDIDATES = [os.environ.get("CROSSVIEW_PG_BINDIR", ""), "/usr/lib/postgresql/15/bin",
                     "/usr/lib/postgresql/16/bin", "/usr/lib/postgresql/17/bin"]


class PostgresUnavailable(Exception):
    """Why no Postgres can be had here (the tests skip with this reason)."""


def _bindir() -> Path:
    for candidate in BINDIR_CANDIDATES:
        if candidate and (Path(candidate) / "initdb").is_file() and (Path(candidate) / "pg_ctl").is_file():
            return Path(candidate)
    found = shutil.which("initdb")
    if found and shutil.which("pg_ctl"):
        return Path(found).resolve().parent
    raise PostgresUnavailable("no initdb/pg_ctl found (set CROSSVIEW_PG_BINDIR, or CROSSVIEW_TEST_POSTGRES_URL "
                              "to a server the tests may create databases on)")


@contextmanager
def throwaway_cluster() -> Iterator[str]:
    """Start a cluster; yields an admin URL (``postgresql+psycopg://postgres@127.0.0.1:PORT/postgres``)."""
    bindir = _bindir()
    prefix: list[str] = []
    owner = None
    if os.geteuid() == 0:
        try:
            owner = pwd.getpwnam("postgres")
        except KeyError:
            raise PostgresUnavailable("running as root, and there is no 'postgres' OS user to run initdb as") from None
        runuser = shutil.which("runuser")
        if runuser is None:
            raise PostgresUnavailable("running as root, and runuser is missing to run initdb as 'postgres'")
        prefix = [runuser, "-u", "postgres", "--"]
    root = Path(tempfile.mkdtemp(prefix="crossview-pg-"))
    if owner is not None:
        os.chown(root, owner.pw_uid, owner.pw_gid)
    data, log = root / "data", root / "server.log"
    port = free_port()

    def run(*cmd: str) -> None:
        done = subprocess.run([*prefix, *cmd], capture_output=True, text=True, timeout=120)
        if done.returncode != 0:
            raise PostgresUnavailable(f"{' '.join(cmd[:2])} failed ({done.returncode}): "
                                      f"{(done.stderr or done.stdout).strip()[-800:]}")

    try:
        run(str(bindir / "initdb"), "-D", str(data), "-U", "postgres", "--auth=trust", "-E", "UTF8", "--no-sync")
        options = (f"-p {port} -h 127.0.0.1 -k {root} -c fsync=off -c synchronous_commit=off "
                   f"-c full_page_writes=off -c max_connections=200")
        run(str(bindir / "pg_ctl"), "-D", str(data), "-l", str(log), "-w", "-t", "60", "-o", options, "start")
    except BaseException:
        shutil.rmtree(root, ignore_errors=True)
        raise
    try:
        yield f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run([*prefix, str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop"],
                       capture_output=True, timeout=60)
        shutil.rmtree(root, ignore_errors=True)


def _admin_connect(admin_url: str):
    import psycopg
    from sqlalchemy.engine import make_url

    url = make_url(admin_url)
    return psycopg.connect(host=url.host, port=url.port or 5432, user=url.username, password=url.password,
                           dbname=url.database or "postgres", autocommit=True, connect_timeout=10)


def check_reachable(admin_url: str) -> None:
    try:
        with _admin_connect(admin_url):
            pass
    except Exception as exc:  # noqa: BLE001 - any failure means: not usable here
        raise PostgresUnavailable(f"cannot connect to {admin_url}: {exc}") from None


@contextmanager
def fresh_database(admin_url: str, template: str | None = None) -> Iterator[str]:
    """A new database on the server of ``admin_url``, dropped afterwards: empty, or a copy of the
    database named ``template`` (which nothing may be connected to, see :func:`migrated_template`)."""
    from sqlalchemy.engine import make_url

    name = f"crossview_test_{uuid.uuid4().hex[:12]}"
    with _admin_connect(admin_url) as conn:
        conn.execute(f'CREATE DATABASE "{name}"' + (f' TEMPLATE "{template}"' if template else ""))
    try:
        yield make_url(admin_url).set(drivername="postgresql+psycopg", database=name).render_as_string(
            hide_password=False)
    finally:
        with _admin_connect(admin_url) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@contextmanager
def migrated_template(admin_url: str) -> Iterator[str]:
    """A database migrated to head once, for :func:`fresh_database` to copy (``CREATE DATABASE ...
    TEMPLATE`` copies its files in about 0.1 s, where running every migration cost 0.4-1.2 s);
    yields its name, dropped at the end. Alembic's engine is disposed when the upgrade returns, so
    no connection is left open on it (a template in use cannot be copied)."""
    from sqlalchemy.engine import make_url

    from crossview.server.store.db import upgrade

    with fresh_database(admin_url) as url:
        upgrade(url)
        yield make_url(url).database
