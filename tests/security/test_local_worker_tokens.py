"""Issue 20, point 8 (tokens): the worker token ``crossview serve --workers N`` makes for its local
workers has a name no other start can take, and the tokens left behind by a server that did not
stop cleanly are revoked at the next start on that host. Real ``crossview serve`` processes (the
revocation beside a running server on SQLite and Postgres, the same-pid restart on SQLite)."""
from __future__ import annotations

import re
import signal
import socket
import subprocess

import pytest

from tests.server.conftest import serve_process, sqlite_only
from tests.support.servers import serve_log
from tests.worker.service import wait_for

HOST = socket.gethostname()


def local_tokens(services) -> set[str]:
    return {t.name for t in services.tokens.list() if t.name.startswith("local-workers-")}


def pid_namespaces_work() -> bool:
    try:
        return subprocess.run(["unshare", "--pid", "--fork", "--mount-proc", "true"], capture_output=True,
                              timeout=30).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def in_a_pid_namespace(on_exit: str) -> tuple[str, ...]:
    """``crossview serve`` as pid 1 of a new pid namespace, as in a container; when ``unshare`` is
    killed (it ignores SIGTERM) the server gets ``on_exit``."""
    return ("unshare", "--pid", "--fork", "--mount-proc", f"--kill-child={on_exit}")


@pytest.mark.skipif(not pid_namespaces_work(), reason="needs unshare --pid (root or user namespaces)")
@sqlite_only("the rule is the server process's: a token named by this host and this pid, left by an unclean stop, "
             "is not taken for a live server's; the revocation at start (a store delete beside a second server on "
             "the same database) is held on Postgres by the test below")
def test_a_restart_with_the_same_pid_after_an_unclean_stop_starts_and_revokes_the_stale_token(settings, services):
    from crossview.server.store.models import Worker

    services.tokens.create("alice", "user")  # the server requires tokens: local workers get one
    with serve_process(settings, "--workers", "1", prefix=in_a_pid_namespace("SIGKILL"), stop=signal.SIGKILL,
                       timeout=180):
        [first] = local_tokens(services)
    assert local_tokens(services) == {first}  # killed: nobody revoked it
    with serve_process(settings, "--workers", "1", prefix=in_a_pid_namespace("SIGTERM"), stop=signal.SIGKILL,
                       timeout=180) as url:
        [second] = local_tokens(services)
        assert second != first
        assert re.fullmatch(rf"local-workers-{re.escape(HOST)}-1-[0-9a-f]{{8}}", second), second
        [second_id] = [t.id for t in services.tokens.list() if t.name == second]

        def registered():
            with services.db.read() as s:
                return s.query(Worker.token_id).filter(Worker.token_id == second_id).count()
        wait_for(registered, 120, "the local worker to register with the new token")
        log = serve_log(settings.data_dir, url)
        assert "Traceback" not in log
        assert f"crossview serve: revoked 1 stale local-worker token(s) of this host: {first}" in log
    wait_for(lambda: not local_tokens(services), 180, "the server to stop (its worker first ends its warm-up) and revoke "
                                                       "its workers' token")


def test_stale_local_worker_tokens_are_revoked_at_start_and_a_running_servers_are_kept(settings, services):
    assert re.fullmatch(r"[A-Za-z0-9.-]{1,40}", HOST), HOST
    services.tokens.create("alice", "user")
    dead = subprocess.Popen(["true"])  # a pid no process has now
    dead.wait()
    stale = {f"local-workers-{HOST}-{dead.pid}-0123abcd", f"local-workers-{dead.pid}"}
    elsewhere = f"local-workers-elsewhere.example-{dead.pid}-89abcdef"  # another host's: not ours to judge
    for name in (*stale, elsewhere):
        services.tokens.create(name, "worker")
    with serve_process(settings, "--workers", "1", timeout=180):
        [first] = local_tokens(services) - {elsewhere}
        assert first not in stale
        with serve_process(settings, "--workers", "0", timeout=180):  # another server on the same database
            assert local_tokens(services) == {first, elsewhere}
        assert local_tokens(services) == {first, elsewhere}
        assert {t.name for t in services.tokens.list()} == {"alice", first, elsewhere}
