"""HTTP byte ranges of a body (a run's recording, read by server/services/recordings.py, and every
stored file: blobs, checkpoints, predictions): one range per request; RFC 9110 lets a server answer
a multi-range request, or a malformed one, with the whole body.

Numbers are bounded where they are parsed (issue 20 point 7; docs/security/bounds.md): a range's
numbers are ASCII digits, and one longer than any body can be (over 18 digits once its leading
zeros are gone) is read as "past any end" without ``int()``, which raises on 5,000 digits. So a
huge start is 416 (RFC 9110: it starts past the end), a huge last byte or suffix is the whole body.
"""
from __future__ import annotations

import re

from fastapi.responses import FileResponse
from starlette.responses import RangeNotSatisfiable as _StarletteRangeNotSatisfiable

RANGE = re.compile(r"^bytes=([0-9]*)-([0-9]*)$", re.ASCII)
PAST_ANY_END = 10**18  # more than any body's size (BIGINT sizes are < 9.3e18; files are far smaller)


class RangeNotSatisfiable(Exception):
    pass


def _number(digits: str) -> int:
    """A range's number, or PAST_ANY_END for one of more than 18 digits (never int() of those)."""
    digits = digits.lstrip("0") or "0"
    return int(digits) if len(digits) <= 18 else PAST_ANY_END


def parse_range(header: str | None, total: int) -> tuple[int, int] | None:
    """``(start, end)`` inclusive for a single ``bytes=`` range; None means the whole body.

    Raises RangeNotSatisfiable when the range lies wholly past the end (answer 416).
    A header that is not one well-formed byte range is ignored, as RFC 9110 allows.
    """
    if not header:
        return None
    match = RANGE.match(header.strip())
    if match is None or match.groups() == ("", ""):
        return None
    first, last = match.groups()
    if first == "":  # the final N bytes
        n = _number(last)
        if n == 0:
            raise RangeNotSatisfiable()
        return max(0, total - n), total - 1
    start = _number(first)
    end = total - 1 if last == "" else min(_number(last), total - 1)
    if last != "" and _number(last) < start:
        return None  # invalid: ignored
    if start >= total:
        raise RangeNotSatisfiable()
    return start, end


class RangedFileResponse(FileResponse):
    """A stored file, its Range header read by :func:`parse_range` rather than Starlette's own
    parser (which answers a 5,000-digit start 400 in plain text, and a reversed range 400): the
    same rules as a recording's. Starlette calls this hook with the header and the file's size
    and sends the whole file for an empty list."""

    @classmethod
    def _parse_range_header(cls, http_range: str, file_size: int) -> list[tuple[int, int]]:
        try:
            span = parse_range(http_range, file_size)
        except RangeNotSatisfiable:
            raise _StarletteRangeNotSatisfiable(file_size) from None
        return [] if span is None else [(span[0], span[1] + 1)]  # Starlette's end is exclusive
