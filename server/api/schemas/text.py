"""Free text in request bodies (a worker's host, a log tail, a comparison's name): any string the
databases can store. PostgreSQL cannot store U+0000 in text: a NUL answers 422 naming the field,
on both backends alike, before anything is written (found by benchmarks/fuzz_api.py as 500s on
Postgres). A lone surrogate (JSON allows ``"\\udc00"``) pydantic's JSON parser already refuses
(422 ``string_unicode``, naming the field).
"""
from __future__ import annotations

from pydantic import AfterValidator


def text_error(value: str) -> str | None:
    """Why ``value`` cannot be stored as text, or None."""
    if "\x00" in value:
        return f"contains a NUL character (\\x00) at {value.index(chr(0))}, which the database cannot store"
    return None


def _storable(value: str) -> str:
    error = text_error(value)
    if error is not None:
        raise ValueError(error)
    return value


# Annotated[str, Field(max_length=...), Storable]: the check runs after pydantic's own.
Storable = AfterValidator(_storable)
