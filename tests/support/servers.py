"""Real servers on loopback, for the tests and the benchmarks (which import it from the
checkout, as they import tests/server/postgres.py): a free port, ``crossview serve`` as a
process that is waited on until ``/api/health`` answers and stopped at the end, and stopping
child processes (SIGTERM, then SIGKILL after a grace period).

It lives with the tests, not in the library: nothing a user runs starts a server this way.
"""
from __future__ import annotations

import os
import socket
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterable, Iterator

import httpx


def free_port() -> int:
    """A loopback port free now (the OS's choice)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_until_healthy(url: str, proc: subprocess.Popen | None, timeout: float, *, what: str = "crossview serve",
                       logs: Callable[[], str] = lambda: "", interval: float = 0.1) -> None:
    """Poll ``url/api/health`` until it answers 200. RuntimeError, with ``logs()``, when ``proc``
    (the server's process, if there is one to watch) exits first, or after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"{what} exited {proc.returncode}: {logs()}")
        try:
            if httpx.get(f"{url}/api/health", timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what} did not answer in {timeout} s: {logs()}")
        time.sleep(interval)


def stop_processes(procs: Iterable[subprocess.Popen], timeout: float = 20, stop: int = signal.SIGTERM) -> None:
    """Send ``stop`` (SIGTERM) to every process still running (in the order given), then wait for
    each; one that has not exited after ``timeout`` seconds is killed."""
    procs = list(procs)
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(stop)
    for proc in procs:
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def serve_log(data_dir: str | Path, url: str) -> str:
    """What the ``crossview serve`` processes of :func:`serve_process` on ``url``'s port beside
    ``data_dir`` printed, oldest start first."""
    port = url.rsplit(":", 1)[1]
    logs = sorted(Path(data_dir).parent.glob(f"serve-{port}-*.log"), key=lambda f: int(f.stem.rsplit("-", 1)[1]))
    return "".join(f.read_text(errors="replace") for f in logs)


@contextmanager
def serve_process(data_dir: str | Path, database_url: str, *args: str, env: dict | None = None,
                  port: int | None = None, cwd: str | Path | None = None, timeout: float = 60,
                  interval: float = 0.1, stop_timeout: float = 20, prefix: tuple[str, ...] = (),
                  stop: int = signal.SIGTERM) -> Iterator[str]:
    """``crossview serve --port PORT ARGS`` as a process on ``data_dir`` and ``database_url`` (the
    environment's, plus ``env``), on a free loopback port unless ``port`` is given; yields its base
    URL once ``/api/health`` answers, and stops it at the end. Its output goes to
    ``serve-<port>-<ns>.log`` beside ``data_dir`` (one file per start). ``prefix`` runs it under
    another command (``unshare``, tests/security/test_local_worker_tokens.py), which is sent
    ``stop`` at the end."""
    port = free_port() if port is None else port
    environment = {**os.environ, "CROSSVIEW_DATA_DIR": str(data_dir), "CROSSVIEW_DATABASE_URL": database_url,
                   **(env or {})}
    log = Path(data_dir).parent / f"serve-{port}-{time.monotonic_ns()}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "wb") as out:
        proc = subprocess.Popen([*prefix, sys.executable, "-m", "crossview.cli", "serve", "--port", str(port), *args],
                                env=environment, stdout=out, stderr=subprocess.STDOUT, cwd=cwd)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_until_healthy(url, proc, timeout, logs=lambda: log.read_text(errors="replace")[-2000:],
                           interval=interval)
        yield url
    finally:
        stop_processes([proc], stop_timeout, stop)
