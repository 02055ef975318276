"""Numbers in requests, bounded where they are parsed (issue 20 point 7; docs/security/bounds.md).

One type per kind of number, used alike for path, query, form and body fields (FastAPI takes a
pydantic ``Field`` in ``Annotated`` for each): a value out of range answers 422 with its location
(``["path", "run"]``) before a route runs, so no store sees it. The bounds are the store's
columns: ids, frames, versions, attempts, segments and iterations are INTEGER (Postgres int4;
SQLite raises OverflowError past 2**63 - 1, which was a 500), byte offsets BIGINT. A 5,000-digit
number is refused by pydantic's parser itself ("exceeded maximum size"), never given to ``int()``.

The rig key of a path (``/api/rigs/{rig}``) is an id or a name: ASCII digits are an id (a rig
name is never all digits, server/api/schemas/names.py), anything else must be a name.
"""
from __future__ import annotations

from typing import Annotated

from pydantic import AfterValidator, Field

from crossview.names import MAX_FRAME, NAME_PATTERN, name_error, shown

MAX_INT = 2**31 - 1      # the store's INTEGER columns (ids, frames, versions, attempts, iterations)
MAX_BIGINT = 2**63 - 1   # its BIGINT columns (byte offsets, sizes)
assert MAX_FRAME == MAX_INT

Id = Annotated[int, Field(ge=1, le=MAX_INT, description=f"an id, 1 to {MAX_INT}")]
Frame = Annotated[int, Field(ge=0, le=MAX_FRAME, description=f"a frame index, 0 to {MAX_FRAME}")]
Version = Annotated[int, Field(ge=1, le=MAX_INT, description=f"a manifest version, 1 to {MAX_INT}")]
Count = Annotated[int, Field(ge=0, le=MAX_INT, description=f"0 to {MAX_INT}")]  # attempts, segments, cursors
Iteration = Annotated[int, Field(ge=1, le=MAX_INT, description=f"an iteration, 1 to {MAX_INT}")]
ByteOffset = Annotated[int, Field(ge=0, le=MAX_BIGINT, description=f"a byte offset, 0 to {MAX_BIGINT}")]

RIG_KEY_RULE = f"a rig is named by its id (1 to {MAX_INT}) or its name"


def _rig_key(key: str) -> str:
    if key.isascii() and key.isdigit():
        digits = key.lstrip("0")
        if not digits or len(digits) > len(str(MAX_INT)) or int(digits) > MAX_INT:  # never int() of 5,000 digits
            raise ValueError(f"a rig id is 1 to {MAX_INT}, got {shown(key)!r}")
        return key
    error = name_error(key)
    if error is not None:
        raise ValueError(f"{RIG_KEY_RULE}, and {error}")
    return key


RigKey = Annotated[str, Field(description=f"{RIG_KEY_RULE}; digits are an id",
                              json_schema_extra={"pattern": NAME_PATTERN, "minLength": 1, "maxLength": 100}),
                   AfterValidator(_rig_key)]
