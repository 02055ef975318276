"""``crossview serve --live``: rerun's own gRPC proxy beside the server, which workers tee their
runs' recordings to and viewers connect to (docs/service.md, "Live view").

It is the SDK's ``rerun --serve-grpc`` as a process of its own, not ``rr.serve_grpc`` inside the
server: that call serves one recording stream of the calling process (the server logs nothing)
and binds every address, while the CLI proxy takes any number of SDK clients (one per run) and
binds the server's address; the proxy's buffer (``--server-memory-limit``) and threads stay out
of the API's process, and it stops with a signal. The binary is the one the rerun-sdk wheel
installs (``rerun_cli``), called directly: its Python launcher would not pass SIGTERM on.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path


def rerun_binary() -> Path:
    """The ``rerun`` CLI of the installed rerun-sdk (RERUN_CLI_PATH overrides it, as rerun's launcher does)."""
    if os.environ.get("RERUN_CLI_PATH"):
        return Path(os.environ["RERUN_CLI_PATH"])
    import rerun_cli

    return Path(rerun_cli.__file__).parent / "rerun"


def _die_with_parent() -> None:
    """In the proxy's process before it runs: SIGTERM when the server's process ends, however it
    ends (killed too), so no proxy outlives its server (Linux: prctl PR_SET_PDEATHSIG)."""
    import ctypes

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def bind_address(host: str) -> str:
    """What ``rerun --bind`` takes for the server's ``--host`` (an IP address, no brackets)."""
    return "127.0.0.1" if host == "localhost" else host.strip("[]")


class LiveProxy:
    """``cors_origins``: the origins (rerun's glob patterns) of pages that may read the stream in a
    browser, besides rerun's own default (http and https on 127.0.0.1 and localhost, any port)."""

    def __init__(self, host: str, port: int, *, memory_limit: str = "1GiB", log_path: Path | None = None,
                 cors_origins: list[str] = ()):
        self.host = bind_address(host)
        self.port = port
        self.memory_limit = memory_limit
        self.log_path = Path(log_path) if log_path else None
        self.cors_origins = list(cors_origins)
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::", "") else self.host
        return f"rerun+http://{f'[{host}]' if ':' in host else host}:{self.port}/proxy"

    def start(self, timeout: float = 30.0) -> "LiveProxy":
        """Start the proxy and wait until it accepts connections; RuntimeError (with its log) if it cannot."""
        binary = rerun_binary()
        if not binary.is_file():
            raise RuntimeError(f"no rerun CLI at {binary} (the rerun-sdk wheel installs it; or set RERUN_CLI_PATH)")
        self._check_port_free()  # else the wait below would take another program's port for the proxy
        # The web viewer crossview serves is another origin than the proxy's port: rerun answers
        # CORS to loopback origins only unless told, so the server's other names are passed (a
        # browser on a lab's network watches through them). Never every origin: the proxy has no
        # token, and any page in a user's browser could then read every live run.
        command = [str(binary), "--serve-grpc", "--bind", self.host, "--port", str(self.port),
                   "--server-memory-limit", self.memory_limit]
        for origin in self.cors_origins:
            command += ["--cors-allow-origin", origin]
        out = open(self.log_path, "ab") if self.log_path else subprocess.DEVNULL
        try:
            self.proc = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                         preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
        finally:
            if self.log_path:
                out.close()
        deadline = time.monotonic() + timeout
        while not self._answers():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                tail = self.log_path.read_text(errors="replace")[-1500:] if self.log_path else ""
                raise RuntimeError(f"rerun --serve-grpc on {self.host}:{self.port} did not start: {tail}".strip())
            time.sleep(0.1)
        return self

    def _check_port_free(self) -> None:
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            try:
                probe.bind((self.host, self.port))
            except OSError as exc:
                raise RuntimeError(f"live proxy: cannot bind {self.host}:{self.port}: {exc.strerror} "
                                   f"(choose another with --live-port or CROSSVIEW_LIVE_PORT)") from None

    def _answers(self) -> bool:
        connect_to = "127.0.0.1" if self.host in ("0.0.0.0", "") else "::1" if self.host == "::" else self.host
        try:
            with socket.create_connection((connect_to, self.port), timeout=1.0):
                return True
        except OSError:
            return False

    def stop(self, timeout: float = 10.0) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.terminate()
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def live_url(settings, host: str | None) -> str | None:
    """The live proxy's URL as a client that reached this server at ``host`` reaches it (a worker
    in its claim, a browser on a run's page): CROSSVIEW_LIVE_URL when set, else that host on the
    proxy's port; None when the server has no live view, or when its proxy listens on loopback
    only and the client came by another name."""
    from crossview.server.core.origins import is_loopback

    if not settings.live:
        return None
    if settings.live_url:
        return settings.live_url
    if (settings.live_host is None or is_loopback(settings.live_host)) and not is_loopback(host or "127.0.0.1"):
        return None  # the proxy listens on loopback only (no --live-host): unreachable from that client
    host = host or "127.0.0.1"
    return f"rerun+http://{f'[{host}]' if ':' in host else host}:{settings.live_port}/proxy"
