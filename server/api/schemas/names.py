"""Names in request bodies, by the library's one rule (crossview.names; docs/security/names.md).

Each type runs the library's check after parsing, so a body field that is not a name answers 422
with the field's location and the rule's message ("'../w' is not a name (it contains '/'); a
name is ..."). The pattern is also in the OpenAPI document (``pattern``, ``maxLength``); the
'..' part of the rule is the check's, as JSON Schema patterns have no look-ahead that every
client understands.
"""
from __future__ import annotations

from typing import Annotated

from pydantic import AfterValidator, Field

from crossview.names import (MAX_METRIC_NAME_LENGTH, MAX_NAME_LENGTH, NAME_PATTERN, NAME_RULE, METRIC_RULE,
                             checked_metric_name, checked_name)


_name, _metric_name = checked_name, checked_metric_name  # crossview.names: one validator each


def _not_only_digits(name: str) -> str:
    if name.isdigit():
        raise ValueError("a rig name cannot be all digits (a number in a path is a rig id)")
    return name


Name = Annotated[str, Field(description=NAME_RULE,
                            json_schema_extra={"pattern": NAME_PATTERN, "minLength": 1, "maxLength": MAX_NAME_LENGTH}),
                 AfterValidator(_name)]
RigName = Annotated[Name, Field(description=f"{NAME_RULE}; not all digits (a number in a path is a rig id)"),
                    AfterValidator(_not_only_digits)]
MetricName = Annotated[str, Field(description=f"{METRIC_RULE}; {NAME_RULE}",
                                  json_schema_extra={"minLength": 1, "maxLength": MAX_METRIC_NAME_LENGTH}),
                       AfterValidator(_metric_name)]
