"""``crossview token first-start`` (server/cli/first_start.py): a deployment's first tokens, made
and printed once; later starts make and print none; nothing half-made on a refusal. Real CLI
processes on a real SQLite database (the compose and Kubernetes tests run it on Postgres)."""
from __future__ import annotations

import re
import stat
import subprocess
import sys

import pytest

USER = re.compile(r"created user token 'admin' \(shown only in this first start's log; revoke it once you made "
                  r"your own\): (cv_\S+)")


def first_start(data, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "crossview.cli", "token", "first-start", "--data-dir", str(data),
                           *args], capture_output=True, text=True, timeout=180)


def store(data):
    from crossview.server.core.settings import Settings
    from crossview.server.services.container import Services

    return Services.open(Settings(data_dir=data))


def test_first_start_makes_and_prints_the_tokens_once(tmp_path):
    data, file = tmp_path / "data", tmp_path / "shared" / "worker-token"
    done = first_start(data, "--worker-token-file", str(file))
    assert done.returncode == 0, done.stderr
    (user,) = USER.findall(done.stdout)
    worker = file.read_text().strip()
    assert worker.startswith("cv_") and worker not in done.stdout + done.stderr
    assert stat.S_IMODE(file.stat().st_mode) == 0o600 and [p.name for p in file.parent.iterdir()] == ["worker-token"]
    services = store(data)
    try:
        assert services.tokens.authenticate(user).role == "user" and services.tokens.authenticate(worker).role == "worker"
        before = [(t.name, t.role) for t in services.tokens.list()]
    finally:
        services.close()
    assert sorted(before) == [("admin", "user"), ("workers", "worker")]

    again = first_start(data, "--worker-token-file", str(file))
    assert again.returncode == 0 and again.stdout == "", again
    assert "first start: done before (the database requires tokens; 2 active): no token created" in again.stderr
    assert "cv_" not in again.stderr and file.read_text().strip() == worker
    services = store(data)
    try:
        assert [(t.name, t.role) for t in services.tokens.list()] == before
    finally:
        services.close()

    file.unlink()  # the shared volume was removed: said, with the way out
    lost = first_start(data, "--worker-token-file", str(file))
    assert lost.returncode == 0 and lost.stdout == "" and not file.exists()
    assert f"warning: {file} holds no worker token, and the workers wait for it" in lost.stderr


def test_first_start_without_a_file_prints_both(tmp_path):
    done = first_start(tmp_path / "data", "--user", "alice", "--worker", "k8s-workers")
    assert done.returncode == 0, done.stderr
    assert re.search(r"created worker token 'k8s-workers': cv_\S+\n", done.stdout)
    assert re.search(r"created user token 'alice' \(.*\): cv_\S+\n", done.stdout)


@pytest.mark.parametrize("args, status, message", [
    (["--user", "a b"], 2, "crossview token: error: --user: 'a b' is not a name"),
    (["--worker", "../x"], 2, "crossview token: error: --worker: '../x' is not a name"),
    (["--user", "same", "--worker", "same"], 2, "--user and --worker are both 'same'"),
    (["--worker-token-file", "{blocked}/worker-token"], 1, "--worker-token-file {blocked}/worker-token: "),
])
def test_a_refused_first_start_makes_nothing(tmp_path, args, status, message):
    blocked = tmp_path / "a-file"
    blocked.write_text("not a folder")
    args = [a.format(blocked=blocked) for a in args]
    data = tmp_path / "data"
    done = first_start(data, *args)
    assert done.returncode == status and message.format(blocked=blocked) in done.stderr, done.stderr
    assert done.stdout == "" and "Traceback" not in done.stderr
    services = store(data)
    try:  # the database never required tokens: the next first start is a first start still
        assert services.tokens.tokens_required() is None and services.tokens.list() == []
    finally:
        services.close()
    assert USER.search(first_start(data).stdout)
