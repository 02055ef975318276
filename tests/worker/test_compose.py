"""docker-compose.yml, run without docker: each service's exact command and environment as a
real process on loopback (Postgres: the tests' real Postgres, with the compose file's user,
password and database), host names and volumes mapped to loopback ports and temporary
folders; the stack trains a comparison pushed through the API with a user token."""
from __future__ import annotations

import os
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


def compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_compose_file_has_the_services_and_a_scalable_worker():
    services = compose()["services"]
    assert set(services) == {"postgres", "server", "worker"}
    assert services["worker"]["deploy"]["replicas"] >= 2 and "ports" not in services["worker"]
    assert services["server"]["environment"]["CROSSVIEW_DATABASE_URL"].startswith("postgresql+psycopg://")
    assert (ROOT / "Dockerfile").is_file() and "TORCH_INDEX" in (ROOT / "Dockerfile").read_text()


def create_role_and_database(admin_url: str, user: str, password: str, database: str) -> None:
    with postgres._admin_connect(admin_url) as conn:
        if not conn.execute("SELECT 1 FROM pg_roles WHERE rolname = %s", (user,)).fetchone():
            conn.execute(f'CREATE ROLE "{user}" LOGIN PASSWORD \'{password}\'')
        conn.execute(f'CREATE DATABASE "{database}" OWNER "{user}"')


class Stack:
    """The compose services as processes: names and volumes rewritten, nothing else."""

    def __init__(self, root: Path, pg_port: int, database: str):
        self.root = root
        self.port = free_port()
        self.replace = {"postgres:5432/crossview": f"127.0.0.1:{pg_port}/{database}",
                        "server:8000": f"127.0.0.1:{self.port}", "--port 8000": f"--port {self.port}"}
        self.procs: list[subprocess.Popen] = []
        self.logs: list[Path] = []
        for service in compose()["services"].values():
            for volume in service.get("volumes", []):
                name, mount = volume.split(":")[:2]
                (root / name).mkdir(parents=True, exist_ok=True)
                self.replace[mount] = str(root / name)

    def rewrite(self, text: str) -> str:
        for old, new in sorted(self.replace.items(), key=lambda kv: -len(kv[0])):
            text = text.replace(old, new)
        return text

    def environment(self, service: dict) -> dict:
        env = {k: self.rewrite(os.path.expandvars(str(v))) for k, v in (service.get("environment") or {}).items()}
        # ${VAR:-default} as compose reads it, with the default when VAR is unset.
        for k, v in env.items():
            if v.startswith("${") and ":-" in v:
                name, default = v[2:-1].split(":-", 1)
                env[k] = os.environ.get(name, default)
        bindir = str(Path(sys.executable).parent)  # `crossview` is the project's entry point
        # PYTHONPATH: this checkout's packages even where the editable install predates one of them.
        return {**os.environ, **env, "PATH": f"{bindir}:{os.environ['PATH']}", "PYTHONPATH": str(ROOT)}

    def start(self, name: str, service: dict) -> subprocess.Popen:
        command = service["command"]
        argv = [self.rewrite(part) for part in (command if isinstance(command, list) else shlex.split(command))]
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


def test_the_compose_stack_trains_a_comparison(postgres_admin_url, synth_folder, tmp_path):
    services = compose()["services"]
    pg = services["postgres"]["environment"]
    database = f"crossview_compose_{time.monotonic_ns()}"
    create_role_and_database(postgres_admin_url, pg["POSTGRES_USER"], pg["POSTGRES_PASSWORD"], database)
    from sqlalchemy.engine import make_url

    stack = Stack(tmp_path, make_url(postgres_admin_url).port, database)
    try:
        server = stack.start("server", services["server"])
        url = f"http://127.0.0.1:{stack.port}"
        wait_until_healthy(url, server, 90, what="the compose server", logs=stack.text)
        health = httpx.get(f"{url}/api/health").json()
        assert health["database"] == "postgresql"
        for _ in range(services["worker"]["deploy"]["replicas"]):
            stack.start("worker", services["worker"])

        env = stack.environment(services["server"])
        made = subprocess.run(["crossview", "token", "create", "alice", "--role", "user"], env=env,
                              capture_output=True, text=True, timeout=120)
        assert made.returncode == 0, made.stderr
        token = made.stdout.strip()
        assert httpx.get(f"{url}/api/rigs").status_code == 401  # the stack has tokens: nothing open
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
    finally:
        stack.stop()
