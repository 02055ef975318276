"""What a web page in the user's browser may ask of the server (docs/security/origins.md).

``BrowserGuard`` runs before everything else, on every HTTP request:

- the Host header must be one of the server's names (server/core/origins.py): a DNS-rebound page
  reaches the server under the attacker's name and gets 400;
- an unsafe method (POST, PUT, PATCH, DELETE) sent by a page of another origin gets 403: its
  Origin must be the server's own or a configured one; without an Origin, a Sec-Fetch-Site of
  ``cross-site`` or ``same-site`` is another page too. Requests that carry neither (curl, the
  worker, the CLI) pass;
- a read of ``/api/...`` that a browser marks as coming from another site's subresource or script
  (Sec-Fetch-Site ``cross-site``/``same-site``, not a navigation) gets 403, except a recording read
  from an origin the recording CORS allows;
- every response says the pages may be framed by their own origin only (clickjacking).
"""
from __future__ import annotations

import json

from crossview.server.api.middleware import RECORDING_PATH, drain
from crossview.server.core.origins import OriginRules

UNSAFE = {"POST", "PUT", "PATCH", "DELETE"}
OTHER_SITES = {"cross-site", "same-site"}
# A refused request's body is read and discarded up to this size before the answer: answering and
# closing while the body still arrives resets the connection, and the client loses the answer
# (CI, 2026-12-21). A larger declared body is not read: its sender may lose the 403.
REFUSED_DRAIN_BYTES = 1024 * 1024
FRAME_HEADERS = [(b"x-frame-options", b"SAMEORIGIN"), (b"content-security-policy", b"frame-ancestors 'self'")]


async def refuse(send, status: int, detail: str) -> None:
    """Answer ``{"detail": ...}`` without running the app."""
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close"), *FRAME_HEADERS]})
    await send({"type": "http.response.body", "body": body})


def _shown(value: str) -> str:
    return repr(value[:200])


def host_refused(host: str) -> str:
    return (f"Host header {_shown(host)} is not a name of this server (allowed: 127.0.0.1, localhost and [::1] on "
            f"any port, and the names given with --allowed-host or CROSSVIEW_ALLOWED_HOSTS)")


def origin_refused(origin: str) -> str:
    return (f"Origin {_shown(origin)} is not this server's origin: a page of another origin may not make this "
            f"request (allowed: the server's own origin, and those given with --allowed-origin or "
            f"CROSSVIEW_ALLOWED_ORIGINS)")


def site_refused(site: str) -> str:
    return f"Sec-Fetch-Site {_shown(site)}: a page of another origin may not make this request"


class BrowserGuard:
    def __init__(self, app, settings):
        self.app = app
        self.rules = OriginRules(settings)

    def refusal(self, scope) -> tuple[int, str] | None:
        """(status, detail) of a request a page may not make; None when it may."""
        headers: dict[bytes, bytes] = {}
        for key, value in scope["headers"]:
            headers.setdefault(key, value)
        host = headers.get(b"host", b"").decode("latin-1")
        if not self.rules.host_allowed(host):
            return 400, host_refused(host)
        method = scope["method"]
        origin = headers.get(b"origin")
        origin = origin.decode("latin-1") if origin is not None else None
        site = headers.get(b"sec-fetch-site", b"").decode("latin-1").strip().lower()
        if method in UNSAFE:
            if origin is not None:
                return None if self.rules.write_origin_allowed(origin, host) else (403, origin_refused(origin))
            return (403, site_refused(site)) if site in OTHER_SITES else None
        if method in ("GET", "HEAD") and site in OTHER_SITES and scope["path"].startswith("/api/"):
            mode = headers.get(b"sec-fetch-mode", b"").decode("latin-1").strip().lower()
            if mode == "navigate":
                return None  # a link followed from another page: the user sees what opens
            if (RECORDING_PATH.match(scope["path"]) and origin is not None
                    and self.rules.recording_origin_allowed(origin, host)):
                return None
            return 403, site_refused(site)
        return None

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        refused = self.refusal(scope)
        if refused is not None:
            length = dict(scope["headers"]).get(b"content-length", b"")
            if length.isdigit() and int(length) <= REFUSED_DRAIN_BYTES:
                await drain(receive, REFUSED_DRAIN_BYTES)
            return await refuse(send, *refused)

        async def framed(event):
            if event["type"] == "http.response.start":
                names = {k.lower() for k, _ in event.get("headers", [])}
                event = {**event, "headers": list(event.get("headers", []))
                         + [(k, v) for k, v in FRAME_HEADERS if k not in names]}
            await send(event)

        await self.app(scope, receive, framed)
