"""The live view of ``crossview serve --live``: the claim names the server's rerun gRPC proxy
(``live_url``), and the worker tees the run's recording to it (crossview/recording.py).

The file recording stays the source of truth; the proxy is a convenience. So the worker first
checks that it can open a TCP connection to the proxy (rerun's own gRPC client waits 5 s for a
proxy it cannot reach, then buffers without bound), streams only then, checks again at every
recording upload, and stops streaming when the proxy went away. Each time the proxy becomes
unreachable it logs one warning, and one line when it is back; never one per run or per upload.
"""
from __future__ import annotations

import logging
import socket
from urllib.parse import urlsplit

log = logging.getLogger("crossview.worker")


def proxy_address(url: str) -> tuple[str, int]:
    """(host, port) of ``rerun+http://host:port/proxy`` (rerun's default port 9876 when none)."""
    parts = urlsplit(url)
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname:
        raise ValueError(f"live_url {url!r}: not a rerun gRPC URL (rerun+http://host:port/proxy)")
    return parts.hostname, parts.port or 9876


def reachable(url: str, timeout: float = 1.0) -> bool:
    try:
        with socket.create_connection(proxy_address(url), timeout=timeout):
            return True
    except (OSError, ValueError):
        return False


class LiveProxy:
    """Whether to tee to the proxy a claim names; remembers what it said about it last."""

    def __init__(self, timeout: float = 1.0):
        self.timeout = timeout
        self._unreachable: set[str] = set()  # proxies warned about, until they answer again

    def url_for(self, url: str | None, run: int) -> str | None:
        """``url`` when the proxy answers now; None (and one warning) when it does not."""
        if not url:
            return None
        if self.check(url):
            log.info("run %s: streaming the recording live to %s", run, url)
            return url
        return None

    def check(self, url: str) -> bool:
        ok = reachable(url, self.timeout)
        if not ok and url not in self._unreachable:
            self._unreachable.add(url)
            log.warning("live proxy %s is unreachable: recording to the file only (the run goes on)", url)
        elif ok and url in self._unreachable:
            self._unreachable.discard(url)
            log.info("live proxy %s answers again", url)
        return ok
