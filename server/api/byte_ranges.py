"""HTTP byte ranges of a body (a run's recording, read by server/services/recordings.py): one
range per request; RFC 9110 lets a server answer a multi-range request, or a malformed one, with
the whole body."""
from __future__ import annotations

import re

RANGE = re.compile(r"^bytes=(\d*)-(\d*)$")


class RangeNotSatisfiable(Exception):
    pass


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
        n = int(last)
        if n == 0:
            raise RangeNotSatisfiable()
        return max(0, total - n), total - 1
    start = int(first)
    end = total - 1 if last == "" else min(int(last), total - 1)
    if last != "" and int(last) < start:
        return None  # invalid: ignored
    if start >= total:
        raise RangeNotSatisfiable()
    return start, end
