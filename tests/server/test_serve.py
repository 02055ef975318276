"""``crossview serve`` and ``crossview token`` as real processes."""
from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path

import httpx
import pytest
from sqlalchemy import select

from tests.server.conftest import serve_process


def crossview(settings, *args, capsys, monkeypatch):
    """The command line's main() in this process (the subprocess path is test_serve_migrates_...)."""
    from crossview.cli import main

    monkeypatch.setenv("CROSSVIEW_DATA_DIR", str(settings.data_dir))
    monkeypatch.setenv("CROSSVIEW_DATABASE_URL", settings.resolved_database_url)
    capsys.readouterr()
    code = main(list(args))
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, out, err)


# The newest migration's revision (its file name's number): a server migrates to head at start.
HEAD = max(p.name[:4] for p in (Path(__file__).parents[2] / "migrations" / "versions").glob("[0-9][0-9][0-9][0-9]_*.py"))


@pytest.mark.empty_database
def test_serve_migrates_and_answers_health(settings):
    with serve_process(settings) as url:
        reply = httpx.get(f"{url}/api/health")
        assert reply.status_code == 200
        assert reply.json()["revision"] == HEAD == "0006"  # migrations/versions: the newest
        assert httpx.get(f"{url}/docs").status_code == 200
        assert "/api/health" in httpx.get(f"{url}/openapi.json").json()["paths"]


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_serve_refuses_a_non_loopback_bind_without_a_token(settings, capsys, monkeypatch):
    done = crossview(settings, "serve", "--host", "0.0.0.0", "--port", "1", capsys=capsys, monkeypatch=monkeypatch)
    assert done.returncode == 2
    assert "refusing to bind 0.0.0.0: the server has no token" in done.stderr


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_token_create_prints_the_token_once_and_stores_only_its_hash(settings, services, capsys, monkeypatch):
    from crossview.server.store.models import Token

    cli = {"capsys": capsys, "monkeypatch": monkeypatch}
    done = crossview(settings, "token", "create", "lab-gpu-1", "--role", "worker", **cli)
    assert done.returncode == 0, done.stderr
    token = done.stdout.strip()
    assert token.startswith("cv_") and len(token) > 30
    with services.db.read() as s:
        rows = s.execute(select(Token.name, Token.role, Token.token_hash)).all()
    assert rows == [("lab-gpu-1", "worker", hashlib.sha256(token.encode()).hexdigest())]
    listed = crossview(settings, "token", "list", **cli)
    assert "lab-gpu-1\tworker" in listed.stdout and token not in listed.stdout
    again = crossview(settings, "token", "create", "lab-gpu-1", **cli)
    assert again.returncode == 1 and "a token named 'lab-gpu-1' exists" in again.stderr  # not a usage error
    bad = crossview(settings, "token", "create", "../gpu", **cli)
    assert bad.returncode == 2 and "is not a name" in bad.stderr
    gone = crossview(settings, "token", "revoke", "nobody", **cli)
    assert gone.returncode == 1 and "no active token named 'nobody'" in gone.stderr
