"""Secrets out of log lines (docs/security/access.md): ``crossview serve`` installs
:class:`RedactSecrets` on uvicorn's log handlers, so the access log never holds a token.

Redacted: the value of any query parameter whose name (percent-decoded) ends in ``token`` or is
``signature`` / ``sig``; anything shaped like a crossview token (``cv_`` and 20 or more URL-safe
characters, ``_`` possibly written ``%5F``) wherever it appears; an ``Authorization`` value or a
``Bearer`` credential.
"""
from __future__ import annotations

import logging
import re
from urllib.parse import unquote_plus

MARK = "<redacted>"
_AUTHORIZATION = re.compile(r"(?i)\b(authorization\s*[:=]\s*)(?:bearer\s+)?[^\s,;&\"']+")
_BEARER = re.compile(r"(?i)\b(bearer\s+)[^\s,;&\"']+")
_PARAMETER = re.compile(r"([?&])([^=&\s#\"]+)=([^&\s#\"]*)")
_TOKEN = re.compile(r"(?<![A-Za-z0-9])cv(?:_|%5[Ff])(?:[A-Za-z0-9-]|_|%5[Ff]){20,}")


def _secret_name(name: str) -> bool:
    name = unquote_plus(name).lower()
    return name.endswith("token") or name in ("signature", "sig")


def _parameter(match: re.Match) -> str:
    if not _secret_name(match.group(2)) or not match.group(3):
        return match.group(0)
    return f"{match.group(1)}{match.group(2)}={MARK}"


def redact(text: str) -> str:
    text = _AUTHORIZATION.sub(lambda m: m.group(1) + MARK, text)
    text = _BEARER.sub(lambda m: m.group(1) + MARK, text)
    text = _PARAMETER.sub(_parameter, text)
    return _TOKEN.sub(MARK, text)


class RedactSecrets(logging.Filter):
    """Rewrites a record's message and string arguments (uvicorn's access records keep their
    argument tuple: client, method, path with query, HTTP version, status)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: redact(v) if isinstance(v, str) else v for k, v in record.args.items()}
        return True
