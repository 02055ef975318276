"""docker-compose.yml, run without docker: each service's exact command and environment as a
real process on loopback (Postgres: the tests' real Postgres, with the compose file's user and
database and the password a user puts in .env), host names and volumes mapped to loopback ports and
temporary folders; the stack trains a comparison pushed through the API with the user token its
first start printed, and a second start on the same volumes creates and prints no token."""
from __future__ import annotations

import os
import re
import secrets
import shlex
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import yaml

from tests.server import postgres
from tests.support.servers import free_port, stop_processes, wait_until_healthy
from tests.worker.service import TINY, wait_for

ROOT = Path(__file__).resolve().parents[2]
VARIABLE = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?:(:-|:\?)([^}]*))?\}")


def compose() -> dict:
    """The file as written, before interpolation."""
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def interpolate(value, env: dict[str, str]):
    """``${VAR}``, ``${VAR:-default}`` and ``${VAR:?error}`` in every string, as docker compose reads
    them (after parsing the YAML); an unset or empty ``:?`` variable is compose's error."""
    if isinstance(value, dict):
        return {k: interpolate(v, env) for k, v in value.items()}
    if isinstance(value, list):
        return [interpolate(v, env) for v in value]
    if not isinstance(value, str):
        return value

    def one(match):
        name, op, arg = match.groups()
        got = env.get(name, "")
        if op == ":?" and not got:
            raise ValueError(f"required variable {name} is missing a value: {arg}")
        return got or (arg if op == ":-" else "")
    return VARIABLE.sub(one, value)


def env_example() -> dict[str, str]:
    """.env.example's KEY=VALUE lines (comments skipped)."""
    lines = (ROOT / ".env.example").read_text().splitlines()
    return dict(line.split("=", 1) for line in lines if line.strip() and not line.lstrip().startswith("#"))


def test_compose_file_has_the_services_and_a_scalable_worker():
    services = compose()["services"]
    assert set(services) == {"postgres", "server", "worker"}
    assert services["worker"]["deploy"]["replicas"] >= 2 and "ports" not in services["worker"]
    assert services["server"]["environment"]["CROSSVIEW_DATABASE_URL"].startswith("postgresql+psycopg://")
    assert (ROOT / "Dockerfile").is_file() and "TORCH_INDEX" in (ROOT / "Dockerfile").read_text()


def test_compose_is_production_shaped():
    from sqlalchemy.engine import make_url

    services = compose()["services"]
    assert all(s.get("restart") == "unless-stopped" for s in services.values()), services
    # Healthchecks: Postgres's pg_isready, the server's GET /api/health; each dependant waits for them.
    assert "pg_isready" in " ".join(services["postgres"]["healthcheck"]["test"])
    assert "/api/health" in " ".join(services["server"]["healthcheck"]["test"])
    assert services["server"]["depends_on"] == {"postgres": {"condition": "service_healthy"}}
    assert services["worker"]["depends_on"] == {"server": {"condition": "service_healthy"}}
    # No password in the file: it comes from .env, and compose refuses to start without one.
    text = (ROOT / "docker-compose.yml").read_text()
    required = "${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env (cp .env.example .env)}"
    assert services["postgres"]["environment"]["POSTGRES_PASSWORD"] == required
    assert services["server"]["environment"]["PGPASSWORD"] == required
    assert make_url(services["server"]["environment"]["CROSSVIEW_DATABASE_URL"]).password is None
    for service in services.values():
        for key, value in (service.get("environment") or {}).items():
            if "PASSWORD" in key.upper():
                assert VARIABLE.fullmatch(str(value)), f"{key}: a literal password in docker-compose.yml"
    assert not re.search(r"://[^/\s:@]+:[^@\s]+@", text), "a password in a URL of docker-compose.yml"
    assert env_example() == {"POSTGRES_PASSWORD": ""}  # a placeholder to fill, no default password
    with pytest.raises(ValueError, match="required variable POSTGRES_PASSWORD is missing a value: set"):
        interpolate(compose(), {**env_example()})
    assert ".env" in (ROOT / ".gitignore").read_text().splitlines()
    # Volumes: the store (Postgres), the blobs (the server's data folder), the worker caches.
    volumes = {s: {v.split(":")[1]: v.split(":")[0] for v in services[s]["volumes"]} for s in services}
    assert volumes["postgres"]["/var/lib/postgresql/data"] == "pgdata"
    assert volumes["server"][services["server"]["environment"]["CROSSVIEW_DATA_DIR"]] == "data"
    worker_command = services["worker"]["command"]
    assert volumes["worker"][worker_command[worker_command.index("--cache-dir") + 1]] == "cache"
    # The spec files a worker may read (init, backbone_weights): a volume of their own, read-only.
    weights = services["worker"]["environment"]["CROSSVIEW_WORKER_WEIGHTS_DIRS"]
    assert volumes["worker"][weights] == "weights" and f"weights:{weights}:ro" in services["worker"]["volumes"]
    assert set(compose()["volumes"]) == {"pgdata", "data", "shared", "cache", "weights"}


def create_role_and_database(admin_url: str, user: str, password: str, database: str) -> None:
    with postgres._admin_connect(admin_url) as conn:
        if not conn.execute("SELECT 1 FROM pg_roles WHERE rolname = %s", (user,)).fetchone():
            conn.execute(f'CREATE ROLE "{user}" LOGIN PASSWORD \'{password}\'')
        conn.execute(f'CREATE DATABASE "{database}" OWNER "{user}"')


class Stack:
    """The compose services as processes: names and volumes rewritten, nothing else."""

    def __init__(self, root: Path, pg_port: int, database: str, env: dict[str, str]):
        self.root = root
        self.port = free_port()
        self.services = interpolate(compose()["services"], env)
        self.replace = {"postgres:5432/crossview": f"127.0.0.1:{pg_port}/{database}",
                        "server:8000": f"127.0.0.1:{self.port}", "--port 8000": f"--port {self.port}",
                        "127.0.0.1:8000": f"127.0.0.1:{self.port}"}
        self.procs: list[subprocess.Popen] = []
        self.logs: list[Path] = []
        for service in self.services.values():
            for volume in service.get("volumes", []):
                name, mount = volume.split(":")[:2]
                (root / name).mkdir(parents=True, exist_ok=True)
                self.replace[mount] = str(root / name)

    def rewrite(self, text: str) -> str:
        for old, new in sorted(self.replace.items(), key=lambda kv: -len(kv[0])):
            text = text.replace(old, new)
        return text

    def environment(self, service: dict) -> dict:
        env = {k: self.rewrite(str(v)) for k, v in (service.get("environment") or {}).items()}
        bindir = str(Path(sys.executable).parent)  # `crossview` is the project's entry point
        # PYTHONPATH: this checkout's packages even where the editable install predates one of them.
        return {**os.environ, **env, "PATH": f"{bindir}:{os.environ['PATH']}", "PYTHONPATH": str(ROOT)}

    def argv(self, command) -> list[str]:
        return [self.rewrite(part) for part in (command if isinstance(command, list) else shlex.split(command))]

    def healthy(self, name: str) -> bool:
        """The service's healthcheck command, run as compose runs it (CMD: the argv after it)."""
        test = self.services[name]["healthcheck"]["test"]
        assert test[0] == "CMD", test
        done = subprocess.run(self.argv(test[1:]), env=self.environment(self.services[name]), capture_output=True,
                              timeout=60)
        return done.returncode == 0

    def start(self, name: str, service: dict) -> subprocess.Popen:
        argv = self.argv(service["command"])
        log = self.root / f"{name}-{len(self.procs)}.log"
        with open(log, "wb") as out:
            proc = subprocess.Popen(argv, env=self.environment(service), stdout=out, stderr=subprocess.STDOUT)
        self.procs.append(proc)
        self.logs.append(log)
        return proc

    def text(self) -> str:
        return "\n".join(f"--- {log.name}\n{log.read_text()[-2000:]}" for log in self.logs)

    def stop(self) -> None:
        stop_processes(reversed(self.procs), timeout=60)


USER_TOKEN = re.compile(r"created user token 'admin' \(.*\): (cv_\S+)")


def test_the_compose_stack_trains_a_comparison(postgres_admin_url, synth_folder, tmp_path):
    # What a user does: copy .env.example to .env and set the password.
    env = {**env_example(), "POSTGRES_PASSWORD": secrets.token_hex(12)}
    services = interpolate(compose()["services"], env)
    pg = services["postgres"]["environment"]
    assert services["server"]["environment"]["PGPASSWORD"] == env["POSTGRES_PASSWORD"] == pg["POSTGRES_PASSWORD"]
    database = f"crossview_compose_{time.monotonic_ns()}"
    create_role_and_database(postgres_admin_url, pg["POSTGRES_USER"], pg["POSTGRES_PASSWORD"], database)
    from sqlalchemy.engine import make_url

    stack = Stack(tmp_path, make_url(postgres_admin_url).port, database, env)
    url = f"http://127.0.0.1:{stack.port}"
    try:
        assert not stack.healthy("server")  # nothing answers yet: the workers would not start
        server = stack.start("server", services["server"])
        wait_until_healthy(url, server, 240, what="the compose server", logs=stack.text)
        assert stack.healthy("server")
        health = httpx.get(f"{url}/api/health").json()
        assert health["database"] == "postgresql"
        for _ in range(services["worker"]["deploy"]["replicas"]):
            stack.start("worker", services["worker"])

        # The first start printed a user token (docker compose logs server) and wrote the worker token.
        first_log = stack.logs[0].read_text()
        found = USER_TOKEN.findall(first_log)
        assert len(found) == 1, first_log
        token = found[0]
        worker_token = (tmp_path / "shared" / "worker-token").read_text().strip()
        assert worker_token.startswith("cv_") and worker_token not in first_log
        assert httpx.get(f"{url}/api/rigs").status_code == 401  # the stack has tokens: nothing open
        env = stack.environment(services["server"])
        pushed = subprocess.run(["crossview", "push", str(synth_folder), "--server", url, "--token", token,
                                 "--quiet"], env=env, capture_output=True, text=True, timeout=300)
        assert pushed.returncode == 0, pushed.stderr
        rig = int(pushed.stdout.split()[-1])
        auth = {"Authorization": f"Bearer {token}"}
        base = {k: v for k, v in TINY.items() if k not in ("name", "rig")}
        reply = httpx.post(f"{url}/api/comparisons", headers=auth, timeout=60, json={
            "rig": str(rig), "base_spec": base, "methods": ["no_aug", "cross"], "labeled": [2]})
        assert reply.status_code == 201, reply.text
        comparison = reply.json()["id"]

        def done():
            results = httpx.get(f"{url}/api/comparisons/{comparison}/results", headers=auth, timeout=30).json()
            return results if results["complete"] else None
        results = wait_for(done, 300, "the comparison to finish: " + stack.text(), interval=0.5)
        assert [row["method"] for row in results["rows"]] == ["no_aug", "cross"]
        assert all(v is not None for row in results["rows"] for v in row["iou"])
        worker_logs = "\n".join(log.read_text() for log in stack.logs if log.name.startswith("worker"))
        assert worker_logs.count("registered as") == services["worker"]["deploy"]["replicas"]
        workers = httpx.get(f"{url}/api/workers", headers=auth, timeout=30).json()["workers"]
        assert len(workers) == services["worker"]["deploy"]["replicas"]
        assert all(w["device"].startswith("cpu (") for w in workers), workers  # spec device auto, no GPU here

        # `docker compose restart server`: the same volumes; no token made, none printed.
        stop_processes([server], timeout=60)
        listed = subprocess.run(["crossview", "token", "list"], env=env, capture_output=True, text=True, timeout=120)
        before = listed.stdout
        server = stack.start("server", services["server"])
        wait_until_healthy(url, server, 240, what="the restarted compose server", logs=stack.text)
        second_log = stack.logs[-1].read_text()
        assert "first start: done before" in second_log and "cv_" not in second_log, second_log
        listed = subprocess.run(["crossview", "token", "list"], env=env, capture_output=True, text=True, timeout=120)
        assert listed.stdout == before and sorted(line.split("\t")[0] for line in before.splitlines()) == \
            ["admin", "workers"]
        assert (tmp_path / "shared" / "worker-token").read_text().strip() == worker_token
        assert httpx.get(f"{url}/api/rigs", headers=auth, timeout=30).status_code == 200  # the printed token still works
    finally:
        stack.stop()
