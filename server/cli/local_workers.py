"""``crossview serve --workers N``: N local ``crossview worker`` processes beside the server.

They are separate processes that speak HTTP to the server like any remote worker (the server
never imports the worker). Each gets its share of the machine's cores for torch and numba, so
that together they never exceed them; each exits when the server's process is gone. When the
server requires tokens, the local workers get a worker token of their own for as long as they run:
``local-workers-<host>-<pid>-<random>`` (a name no other start takes, even one that gets the same
pid, the rule in containers). A server that did not stop cleanly leaves its token active; the next
start on that host revokes it (:func:`stale_tokens`). With ``--gpus 0,1`` worker i sees only GPU
``gpus[i % len(gpus)]`` (``CUDA_VISIBLE_DEVICES``), its ``cuda:0``; its ``--device`` stays ``auto``
(worker/device.py), so a worker whose torch sees no CUDA trains on the CPU and says so.
"""
from __future__ import annotations

import os
import re
import secrets
import signal
import socket
import subprocess
import sys
from pathlib import Path

from crossview.threads import thread_environment, threads_per_worker

TOKEN_PREFIX = "local-workers-"
MAX_GPU_INDEX = 255  # --gpus: a GPU index is 0..255 (CUDA_VISIBLE_DEVICES' ordinals), at most 64 of them
# local-workers-<host>-<pid>-<8 hex>, and the name before issue 20: local-workers-<pid>.
_TOKEN_NAME = re.compile(rf"{TOKEN_PREFIX}(?:(?P<host>[A-Za-z0-9.-]+)-(?P<pid>\d+)-[0-9a-f]{{8}}|(?P<old>\d+))")


def parse_gpus(text: str) -> list[int]:
    """``--gpus 0,1``: distinct GPU indices; ValueError naming the bad value (argparse shows it as a usage error)."""
    parts = text.split(",")
    if len(parts) > 64:
        raise ValueError(f"{len(parts)} GPUs given, at most 64")
    gpus = []
    for part in parts:
        part = part.strip()
        if not (part.isascii() and part.isdigit() and len(part) <= 3 and int(part) <= MAX_GPU_INDEX):
            raise ValueError(f"{part[:20]!r} is not a GPU index (0 to {MAX_GPU_INDEX}); expected e.g. --gpus 0,1")
        if int(part) in gpus:
            raise ValueError(f"GPU {int(part)} is given twice")
        gpus.append(int(part))
    return gpus


def gpu_of(worker: int, gpus: list[int]) -> int:
    """The GPU local worker ``worker`` is pinned to: round robin, so N workers on len(gpus) GPUs share them evenly."""
    return gpus[worker % len(gpus)]


def this_host() -> str:
    """The host part of the token names: the host name in letters, digits, ``.`` and ``-``, at most 40."""
    return re.sub(r"[^A-Za-z0-9.-]", "-", socket.gethostname())[:40] or "host"


def token_name(pid: int | None = None) -> str:
    return f"{TOKEN_PREFIX}{this_host()}-{os.getpid() if pid is None else pid}-{secrets.token_hex(4)}"


def serving(pid: int) -> bool:
    """Whether ``pid`` is another ``crossview serve`` process of this host (alive, not this one)."""
    if pid == os.getpid():
        return False  # the server that had this pid is gone: this process has it now
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except FileNotFoundError:
        return not Path("/proc/self").exists()  # no /proc to tell (not Linux): alive counts as serving
    except OSError:
        return True
    return b"serve" in argv and any(b"crossview" in a for a in argv)


def stale_tokens(names: list[str]) -> list[str]:
    """The local-worker tokens among ``names`` whose server is gone: made on this host (or named
    the old way, without a host) by a process that is no ``crossview serve`` any more."""
    stale = []
    for name in names:
        match = _TOKEN_NAME.fullmatch(name)
        if match is None or match["host"] not in (None, this_host()):
            continue
        if not serving(int(match["pid"] or match["old"])):
            stale.append(name)
    return stale


def client_host(host: str) -> str:
    """Where a local worker reaches a server bound to ``host`` (an any-address bind answers on loopback)."""
    if host in ("0.0.0.0", "", "::", "[::]"):
        return "127.0.0.1"
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


class LocalWorkers:
    def __init__(self, server_url: str, count: int, cache_dir: Path, *, threads: int | None = None,
                 token: str | None = None, log_dir: Path | None = None, gpus: list[int] | None = None):
        self.server_url = server_url
        self.count = count
        self.cache_dir = Path(cache_dir)
        self.threads = threads or threads_per_worker(count)
        self.token = token
        self.log_dir = Path(log_dir) if log_dir else None
        self.gpus = list(gpus or [])  # each worker sees only its GPU (CUDA_VISIBLE_DEVICES), as cuda:0
        self.procs: list[subprocess.Popen] = []
        self.token_name: str | None = None  # the token made for them, revoked when they stop

    def start(self) -> list[int]:
        env = {**os.environ, **thread_environment(self.threads)}
        if self.token:
            env["CROSSVIEW_WORKER_TOKEN"] = self.token
        for i in range(self.count):
            command = [sys.executable, "-m", "crossview.cli", "worker", "--server", self.server_url,
                       "--threads", str(self.threads), "--cache-dir", str(self.cache_dir),
                       "--name", f"local-{i}", "--parent-pid", str(os.getpid())]
            worker_env = env
            if self.gpus:
                worker_env = {**env, "CUDA_VISIBLE_DEVICES": str(gpu_of(i, self.gpus))}
                command += ["--device", "auto"]  # its one visible GPU, whatever CROSSVIEW_WORKER_DEVICE says
            out = None
            if self.log_dir is not None:
                self.log_dir.mkdir(parents=True, exist_ok=True)
                out = open(self.log_dir / f"worker-{i}.log", "ab")
            self.procs.append(subprocess.Popen(command, env=worker_env, stdout=out, stderr=subprocess.STDOUT if out else None))
            if out is not None:
                out.close()
        return [p.pid for p in self.procs]

    def stop(self, timeout: float = 60.0) -> None:
        """SIGTERM: each worker checkpoints and releases its run; killed if it takes longer than ``timeout``."""
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.procs:
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
