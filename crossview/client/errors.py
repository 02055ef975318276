"""The client's errors: the server refused (ApiError, NotFound for a 404), or could not be reached
(ServerUnreachable). Each message is one line naming what was asked and the server's answer."""
from __future__ import annotations


class ClientError(Exception):
    """Base: a request to a crossview server did not do what was asked."""


class ServerUnreachable(ClientError):
    """No answer: refused connection, DNS, TLS, timeout. ``url`` is the server's base URL."""

    def __init__(self, what: str, url: str, reason: str):
        self.what, self.url, self.reason = what, url, reason
        super().__init__(f"{what}: cannot reach {url}: {reason}")


class ApiError(ClientError):
    """The server answered with a status outside the one(s) asked for.

    ``status`` is the HTTP status, ``detail`` the API's ``detail`` as sent (a string, or for a
    refused body a list of ``{loc, msg, ...}`` naming each bad field), ``message`` it in one line.
    """

    def __init__(self, what: str, status: int, detail, message: str):
        self.what, self.status, self.detail, self.message = what, status, detail, message
        super().__init__(f"{what}: the server answered {status}: {message}")


class NotFound(ApiError):
    """A 404: no such rig, run or comparison, or the run has not produced this yet."""


def detail_message(detail) -> str:
    """The API's ``detail`` in one line: a refused body's problems as ``field: message; ...``."""
    if isinstance(detail, list):
        return "; ".join(f"{'.'.join(str(p) for p in item.get('loc', [])[1:])}: {item.get('msg')}"
                         if isinstance(item, dict) else str(item) for item in detail)
    if isinstance(detail, dict):  # e.g. a 409 that lists the runs using a rig
        return str(detail.get("message", detail))
    return detail if isinstance(detail, str) else str(detail)


def error_of(what: str, status: int, body: bytes, text: str) -> ApiError:
    """The ApiError (NotFound for 404) of an answer whose body is ``body``/``text``."""
    import json

    try:
        data = json.loads(body)
        detail = data.get("detail", text) if isinstance(data, dict) else data
    except ValueError:
        detail = text[:500]
    kind = NotFound if status == 404 else ApiError
    return kind(what, status, detail, detail_message(detail))
