"""The experiment spec's JSON Schema: ``GET /api/spec/schema`` (docs/spec.md, docs/web.md).

Its defaults, bounds and choices are ExperimentSpec's, where they are typed once; the browser's
launch form and comparison page read them from here instead of typing their own.
"""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from crossview.server.api.deps import UserDep
from crossview.server.api.errors import ERRORS

router = APIRouter(prefix="/api", tags=["spec"], responses={code: ERRORS[code] for code in (401, 403)})


@router.get("/spec/schema", response_model=dict[str, Any],
            summary="The experiment spec's JSON Schema, every field's default included")
def spec_schema(_: UserDep) -> dict[str, Any]:
    """ExperimentSpec's JSON Schema (draft 2020-12): ``properties`` holds every field with its
    ``default`` (all but ``rig``, the one ``required``), its bounds (``minimum``,
    ``exclusiveMinimum``, ...) and its choices (``enum``); ``$defs`` holds CrossSupervision."""
    # Imported here, not at the top: the app starts without crossview's training package.
    from crossview.train.spec import spec_json_schema

    return spec_json_schema()
