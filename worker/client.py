"""The worker's HTTP client of the server: bearer token, and retries with backoff while the
server is unreachable or answers 5xx (a restart, a proxy in between), so that a worker outlives
a server restart. A 4xx is an answer, never retried: 409 means the worker lost the run."""
from __future__ import annotations

import logging
import time
from typing import Any, Callable

import httpx

log = logging.getLogger("crossview.worker")

RETRYABLE_STATUS = {500, 502, 503, 504}


class ApiError(Exception):
    def __init__(self, status: int, detail: Any, method: str, path: str):
        super().__init__(f"{method} {path}: {status} {detail}")
        self.status = status
        self.detail = detail


class LeaseLost(ApiError):
    """409: the server refused a write because this worker no longer holds the run (detail says why)."""


class ServerUnreachable(Exception):
    pass


class Backoff:
    """Exponential backoff: first, 2 first, 4 first, ... up to ``longest`` seconds."""

    def __init__(self, first: float = 0.2, longest: float = 5.0):
        self.first, self.longest, self.next = first, longest, first

    def wait(self, sleep: Callable[[float], None] = time.sleep) -> float:
        waited = self.next
        sleep(waited)
        self.next = min(self.next * 2, self.longest)
        return waited


class ServerClient:
    def __init__(self, url: str, token: str | None = None, *, timeout: float = 60.0,
                 give_up_after: float = 3600.0, stopping: Callable[[], bool] = lambda: False):
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._args = (url, token, timeout, give_up_after, stopping)
        self.url = url.rstrip("/")
        self.http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout)
        self.give_up_after = give_up_after
        self.stopping = stopping

    def clone(self) -> "ServerClient":
        """A client of its own (connections not shared), e.g. for the heartbeat thread."""
        url, token, timeout, give_up_after, stopping = self._args
        return ServerClient(url, token, timeout=timeout, give_up_after=give_up_after, stopping=stopping)

    def close(self) -> None:
        self.http.close()

    def request(self, method: str, path: str, *, retry: bool = True, **kwargs) -> httpx.Response:
        """One API call; retried with backoff on connection errors and 5xx for ``give_up_after`` s."""
        backoff = Backoff()
        started = time.monotonic()
        while True:
            problem = None
            try:
                reply = self.http.request(method, path, **kwargs)
                if reply.status_code not in RETRYABLE_STATUS:
                    break
                problem = f"{reply.status_code} {reply.text[:200]}"
            except httpx.TransportError as exc:
                problem = f"{type(exc).__name__}: {exc}"
            if not retry or time.monotonic() - started > self.give_up_after or self.stopping():
                raise ServerUnreachable(f"{method} {path}: {problem}")
            log.warning("%s %s: %s; retrying in %.1f s", method, path, problem, backoff.next)
            backoff.wait()
        if reply.status_code >= 400:
            try:
                detail = reply.json().get("detail")
            except ValueError:
                detail = reply.text
            kind = LeaseLost if reply.status_code == 409 else ApiError
            raise kind(reply.status_code, detail, method, path)
        return reply

    def json(self, method: str, path: str, **kwargs) -> Any:
        reply = self.request(method, path, **kwargs)
        return None if reply.status_code == 204 or not reply.content else reply.json()

    def download(self, path: str, out, **kwargs) -> None:
        """Stream ``path`` into the open binary file ``out`` (retried from the start on failure)."""
        backoff = Backoff()
        started = time.monotonic()
        while True:
            try:
                out.seek(0)
                out.truncate()
                with self.http.stream("GET", path, **kwargs) as reply:
                    if reply.status_code in RETRYABLE_STATUS:
                        raise httpx.RemoteProtocolError(f"{reply.status_code}")
                    if reply.status_code >= 400:
                        reply.read()
                        raise ApiError(reply.status_code, reply.text[:500], "GET", path)
                    for block in reply.iter_bytes(1 << 20):
                        out.write(block)
                return
            except httpx.TransportError as exc:
                if time.monotonic() - started > self.give_up_after or self.stopping():
                    raise ServerUnreachable(f"GET {path}: {exc}") from None
                log.warning("GET %s: %s; retrying in %.1f s", path, exc, backoff.next)
                backoff.wait()
