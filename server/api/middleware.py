"""ASGI middleware: the upload size limit (413), and CORS only for reads of recordings."""
from __future__ import annotations

import json
import re

from starlette.exceptions import HTTPException

RECORDING_PATH = re.compile(r"^/api/runs/[^/]+/recording\.rrd$")


async def _send_json(send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})


class _TooLarge(HTTPException):
    """Raised from ``receive``: an HTTPException, so the body parser passes it on and the app
    answers it (413) like any other; caught here too in case it escapes before a response."""

    def __init__(self, detail: str):
        super().__init__(413, detail)


# After refusing a body, read and discard up to this much more of it before answering: closing a
# socket with unread bytes resets the connection, and the client would lose the 413.
DRAIN_BYTES = 64 * 1024 * 1024


async def drain(receive, budget: int) -> None:
    """Read and discard the request body, at most about ``budget`` bytes of it."""
    while budget > 0:
        event = await receive()
        if event["type"] != "http.request":
            return
        budget -= len(event.get("body", b""))
        if not event.get("more_body", False):
            return


class UploadLimit:
    """Refuse a request body over ``max_bytes``: at once by its Content-Length, or while it streams."""

    def __init__(self, app, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        message = (f"request body over the upload limit of {self.max_bytes} bytes (CROSSVIEW_MAX_UPLOAD_BYTES)")
        length = dict(scope["headers"]).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            if int(length) <= self.max_bytes + DRAIN_BYTES:
                await drain(receive, DRAIN_BYTES)
            return await _send_json(send, 413, message)
        received = 0
        started = False

        async def limited_receive():
            nonlocal received
            event = await receive()
            if event["type"] == "http.request":
                received += len(event.get("body", b""))
                if received > self.max_bytes:
                    if event.get("more_body", False):
                        await drain(receive, DRAIN_BYTES)
                    raise _TooLarge(message)
            return event

        async def tracking_send(event):
            nonlocal started
            if event["type"] == "http.response.start":
                started = True
            await send(event)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except _TooLarge:
            if not started:
                await _send_json(send, 413, message)


class RecordingCors:
    """CORS headers for GET/HEAD of ``/api/runs/{run}/recording.rrd`` only: to the server's own
    origin (the bundled viewer, /viewer/) and the configured ``recording_cors_origins`` (e.g. rerun's
    web viewer elsewhere); every other route stays same-origin (docs/security/origins.md)."""

    def __init__(self, app, settings):
        from crossview.server.core.origins import OriginRules

        self.app = app
        self.rules = OriginRules(settings)

    def _allowed(self, origin: str, host: str) -> str | None:
        return origin if self.rules.recording_origin_allowed(origin, host) else None

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or not RECORDING_PATH.match(scope["path"]):
            return await self.app(scope, receive, send)
        headers = dict(scope["headers"])
        origin = headers.get(b"origin", b"").decode("latin-1")
        allowed = self._allowed(origin, headers.get(b"host", b"").decode("latin-1")) if origin else None
        cors = [(b"access-control-allow-origin", allowed.encode()),
                (b"access-control-expose-headers", b"Content-Length, Content-Range, ETag, Accept-Ranges"),
                (b"vary", b"Origin")] if allowed else []
        if scope["method"] == "OPTIONS" and b"access-control-request-method" in headers:
            requested = headers[b"access-control-request-method"].upper()
            ok = allowed is not None and requested in (b"GET", b"HEAD")
            await send({"type": "http.response.start", "status": 204 if ok else 403, "headers": cors + (
                [(b"access-control-allow-methods", b"GET, HEAD"),
                 (b"access-control-allow-headers", b"Range, If-None-Match, Authorization"),
                 (b"access-control-max-age", b"600")] if ok else [])})
            await send({"type": "http.response.body", "body": b""})
            return

        async def with_cors(event):
            if event["type"] == "http.response.start" and cors and scope["method"] in ("GET", "HEAD"):
                event = {**event, "headers": list(event.get("headers", [])) + cors}
            await send(event)

        await self.app(scope, receive, with_cors)
