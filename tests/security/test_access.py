"""Issue 20, point 1: access is a mode fixed when ``crossview serve`` starts, never opened by a
request (docs/security/access.md). Real ``crossview serve`` processes and the real ``crossview
token`` command, on SQLite and Postgres; every refusal leaves the store as it was."""
from __future__ import annotations


import httpx
import pytest
from sqlalchemy import insert

from tests.server.conftest import serve_process
from tests.support.servers import serve_log
from tests.server.snapshot import unchanged
from tests.server.test_serve import crossview

MISSING = {"detail": "missing bearer token (Authorization: Bearer <token>)"}
REVOKED = {"detail": "unknown or revoked token"}
WORKER = {"name": "w", "host": "h", "device": "cpu", "torch_version": "x"}


@pytest.fixture
def cli(settings, capsys, monkeypatch):
    """``crossview ...`` (the command line's main()) on the test's data folder and database."""
    def run(*args: str):
        done = crossview(settings, *args, capsys=capsys, monkeypatch=monkeypatch)
        assert done.returncode == 0, done.stderr
        return done
    return run


def bearer(token: str) -> dict:
    return {"Authorization": f"Bearer {token}"}


def access_line(settings, url: str) -> str:
    """The line ``crossview serve`` printed about its access mode (its log is tests/server/conftest.py's)."""
    log = serve_log(settings.data_dir, url)
    lines = [line for line in log.splitlines() if line.startswith("crossview serve: access: ")]
    assert len(lines) == 1, log[-3000:]
    return lines[0]


def refused_without_a_token(url: str, services) -> None:
    """Every kind of request without a token answers 401 and writes nothing."""
    with unchanged(services), httpx.Client(base_url=url, timeout=60) as client:
        answers = [client.get("/api/rigs"), client.post("/api/rigs", json={"name": "dome"}),
                   client.post("/api/worker/register", json=WORKER)]
    assert [(a.status_code, a.json()) for a in answers] == [(401, MISSING)] * 3
    assert all(a.headers["www-authenticate"] == "Bearer" for a in answers)


def test_revoking_the_last_token_keeps_the_server_closed(settings, services, cli):
    alice = cli("token", "create", "alice", "--role", "user").stdout.strip()
    with serve_process(settings, "--workers", "0") as url:
        refused_without_a_token(url, services)
        assert httpx.get(f"{url}/api/rigs", headers=bearer(alice)).status_code == 200
        cli("token", "revoke", "alice")
        refused_without_a_token(url, services)
        with unchanged(services):
            revoked = httpx.get(f"{url}/api/rigs", headers=bearer(alice))
        assert (revoked.status_code, revoked.json()) == (401, REVOKED)
        bob = cli("token", "create", "bob", "--role", "user").stdout.strip()  # no restart needed
        assert httpx.post(f"{url}/api/rigs", json={"name": "dome"}, headers=bearer(bob)).status_code == 201
        assert access_line(settings, url).startswith("crossview serve: access: tokens-required")


def test_a_restart_with_every_token_revoked_still_requires_tokens(settings, services, cli):
    cli("token", "create", "alice", "--role", "user")
    cli("token", "revoke", "alice")
    with serve_process(settings, "--workers", "0") as url:
        refused_without_a_token(url, services)
        assert httpx.get(f"{url}/api/health").status_code == 200
        line = access_line(settings, url)
        assert line.startswith("crossview serve: access: tokens-required (this database has required tokens "
                               "since "), line
        assert line.endswith("; no active token: every request answers 401 until `crossview token create` "
                             "makes one"), line


def test_serve_is_open_on_loopback_only_until_it_is_started_with_require_tokens(settings, services, cli):
    with serve_process(settings, "--workers", "0") as url:
        assert httpx.get(f"{url}/api/rigs").status_code == 200
        open_line = access_line(settings, url)
    with serve_process(settings, "--workers", "0", "--require-tokens") as url:
        refused_without_a_token(url, services)
        required_line = access_line(settings, url)
    with serve_process(settings, "--workers", "0") as url:  # the database remembers
        refused_without_a_token(url, services)
        alice = cli("token", "create", "alice").stdout.strip()
        assert httpx.get(f"{url}/api/rigs", headers=bearer(alice)).status_code == 200
        remembered_line = access_line(settings, url)
    assert open_line == ("crossview serve: access: open-on-loopback (no token needed: bound to loopback 127.0.0.1, "
                         "no token was ever created on this database and --require-tokens was not given)")
    assert required_line == ("crossview serve: access: tokens-required (--require-tokens); no active token: every "
                             "request answers 401 until `crossview token create` makes one")
    assert remembered_line.startswith("crossview serve: access: tokens-required (this database has required tokens "
                                      "since "), remembered_line


def test_a_server_on_all_addresses_stays_closed_when_its_last_token_is_revoked(settings, services, cli):
    alice = cli("token", "create", "alice", "--role", "user").stdout.strip()
    with serve_process(settings, "--workers", "0", "--host", "0.0.0.0") as url:
        assert httpx.get(f"{url}/api/rigs", headers=bearer(alice)).status_code == 200
        cli("token", "revoke", "alice")
        refused_without_a_token(url, services)
        assert access_line(settings, url) == ("crossview serve: access: tokens-required (bound to 0.0.0.0, not a "
                                              "loopback address)")


def test_revoking_every_token_lets_nobody_write_for_a_workers_run(settings, services, cli):
    """The issue's case: once the tokens were revoked, a request without any token posted a result
    for a run that a token's worker held."""
    from crossview.server.store.runs import NewRun

    token = cli("token", "create", "gpu-1", "--role", "worker").stdout.strip()
    rig = services.rigs.create("dome")
    manifest = services.rigs.manifest(rig.id)
    [run] = services.runs.create([NewRun(rig.id, manifest.id, manifest.hash, {"iterations": 3}, "no_aug", ["cam00"])])
    with serve_process(settings, "--workers", "0") as url, httpx.Client(base_url=url, timeout=60) as client:
        worker = client.post("/api/worker/register", json=WORKER, headers=bearer(token)).json()["id"]
        claim = client.post("/api/worker/claim", json={"worker": worker}, headers=bearer(token))
        assert claim.status_code == 200 and claim.json()["run"] == run.id
        cli("token", "revoke", "gpu-1")
        lease = {"worker": worker, "attempt": 1}
        with unchanged(services):
            answers = [client.post(f"/api/worker/runs/{run.id}/result", json={**lease, "state": "succeeded",
                                                                               "result": {"metrics": {"iou": 1.0}}}),
                       client.post(f"/api/worker/runs/{run.id}/heartbeat", json=lease),
                       client.post("/api/worker/claim", json={"worker": worker})]
        assert [(a.status_code, a.json()) for a in answers] == [(401, MISSING)] * 3
    assert services.runs.get(run.id).state == "running"


def test_the_anonymous_principal_speaks_only_for_workers_registered_without_a_token(api):
    """Defence in depth on an open server: the anonymous principal (no token) is not a wildcard.
    A worker registered with a token since revoked (the row written past TokenStore.create,
    which would close the server) is not reachable without a token, and an anonymous worker
    writes only to the runs it holds (the store's lease check)."""
    from crossview.server.store.models import Token, utcnow
    from crossview.server.store.runs import NewRun

    services = api.services
    with services.db.write() as s:
        token_id = s.execute(insert(Token).values(name="old", role="worker", token_hash="0" * 64, created_at=utcnow(),
                                                  revoked_at=utcnow()).returning(Token.id)).scalar_one()
    rig = services.rigs.create("dome")
    manifest = services.rigs.manifest(rig.id)
    runs = services.runs.create([NewRun(rig.id, manifest.id, manifest.hash, {"iterations": 3}, "no_aug", ["cam00"])
                                 for _ in range(2)])
    tokened = services.runs.register_worker("tokened", token_id=token_id)
    assert services.runs.claim(tokened, 60).id == runs[0].id
    with unchanged(services):
        answers = [api.post("/api/worker/claim", json={"worker": tokened}),
                   api.post(f"/api/worker/runs/{runs[0].id}/heartbeat", json={"worker": tokened, "attempt": 1}),
                   api.post(f"/api/worker/runs/{runs[0].id}/result",
                            json={"worker": tokened, "attempt": 1, "state": "failed", "error": "x"})]
    assert [(a.status_code, a.json()) for a in answers] == [
        (403, {"detail": f"worker {tokened} was registered with another token"})] * 3

    a = api.post("/api/worker/register", json=WORKER).json()["id"]
    b = api.post("/api/worker/register", json=WORKER).json()["id"]
    assert api.post("/api/worker/claim", json={"worker": a}).json()["run"] == runs[1].id
    with unchanged(services):
        foreign = api.post(f"/api/worker/runs/{runs[1].id}/result",
                           json={"worker": b, "attempt": 1, "state": "failed", "error": "x"})
    assert foreign.status_code == 409, foreign.text
    assert foreign.json()["detail"] == (f"run {runs[1].id}: lease taken over: attempt 1 is held by worker {a}; "
                                        f"worker {b} holds attempt 1 no longer")


@pytest.mark.empty_database
def test_a_database_that_had_tokens_before_the_access_flag_keeps_requiring_them(database_url):
    """Migration 0002 sets the flag from any token row, revoked ones included (the rule of the code
    before it: a server that had a token required one)."""
    from crossview.server.store.db import Database, upgrade
    from crossview.server.store.models import Token, utcnow
    from crossview.server.store.tokens import TokenStore

    upgrade(database_url, "0001")
    db = Database(database_url)
    try:
        created = utcnow().replace(microsecond=0)
        with db.write() as s:
            s.execute(insert(Token).values(name="alice", role="user", token_hash="0" * 64, created_at=created,
                                           revoked_at=created))
        upgrade(database_url)
        assert TokenStore(db).tokens_required() == (created, "a token existed before migration 0002")
    finally:
        db.dispose()


@pytest.mark.empty_database
def test_a_database_without_tokens_before_the_access_flag_stays_open(database_url):
    from crossview.server.store.db import Database, upgrade
    from crossview.server.store.tokens import TokenStore

    upgrade(database_url, "0001")
    upgrade(database_url)
    db = Database(database_url)
    try:
        assert TokenStore(db).tokens_required() is None
    finally:
        db.dispose()
