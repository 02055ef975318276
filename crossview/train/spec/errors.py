"""The spec's one error: :class:`SpecError`, a ``ValueError`` whose message names the field(s)."""
from __future__ import annotations

from typing import Sequence

from pydantic import ValidationError

from crossview.errors import CrossviewError


class SpecError(CrossviewError):
    """An experiment spec is invalid. ``fields`` lists the offending field names."""

    def __init__(self, message: str, fields: Sequence[str] = ()):
        self.fields = list(fields)
        super().__init__(message)

    @classmethod
    def from_validation_error(cls, error: ValidationError) -> "SpecError":
        problems, fields = [], []
        for item in error.errors():
            original = (item.get("ctx") or {}).get("error")
            if item["loc"]:
                name = ".".join(str(part) for part in item["loc"])
                # list items (loc ('frames', 2)) are reported under their field.
                fields.append(str(item["loc"][0]))
                problems.append(f"spec field {name!r}: {item['msg']}")
            elif isinstance(original, CrossFieldError):
                fields.extend(original.fields)
                problems.append(str(original))
            else:
                problems.append(f"spec: {item['msg']}")
        return cls("; ".join(problems), fields)


class CrossFieldError(ValueError):
    """Raised by model validators: a constraint between fields, naming all of them
    (:meth:`SpecError.from_validation_error` turns it into a SpecError with those fields)."""

    def __init__(self, fields: Sequence[str], problem: str):
        self.fields = list(fields)
        names = " and ".join(repr(f) for f in fields)
        super().__init__(f"spec fields {names}: {problem}" if len(fields) > 1 else f"spec field {names}: {problem}")
