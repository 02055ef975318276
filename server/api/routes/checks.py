"""The calibration-and-mask check of a rig (background, kept per manifest) and the hull picture."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Response, status
from fastapi.responses import JSONResponse

from crossview.server.api.deps import ServicesDep, UserDep
from crossview.server.api.errors import ERRORS
from crossview.server.api.schemas.bounds import Frame, RigKey, Version
from crossview.server.api.schemas.rigs import CheckRead, ManifestRef

router = APIRouter(prefix="/api/rigs/{rig}", tags=["check"], responses=ERRORS)


@router.get("/check", response_model=CheckRead, responses={202: {"model": CheckRead,
                                                                "description": "computing; progress in done/total"}})
def check(rig: RigKey, services: ServicesDep, _: UserDep,
          frame: Annotated[Frame | None, Query(description="default: the first frame with masks of two or "
                                             "more cameras")] = None,
          version: Annotated[Version | None, Query(description="manifest version; default the latest")] = None):
    """Per view: cover, excess, verdict and the source that carves most (``crossview check``).

    Computed once per manifest and frame, in the background: 202 with progress until the table is ready.
    """
    manifest = services.rigs.manifest(rig, version)
    record = services.checks.request(manifest, frame)
    table = record.result if record.state == "done" and record.result else {}
    body = CheckRead(manifest=ManifestRef(version=manifest.version, hash=manifest.hash), frame=record.frame,
                     state=record.state, done=record.done, total=record.total,
                     # One line (a row from before check_error kept its traceback after the first).
                     error=record.error.splitlines()[0][:300] if record.error else record.error,
                     passed=table.get("passed"), size=table.get("size"), threshold=table.get("threshold"),
                     views=table.get("views"))
    if record.state in ("queued", "running"):
        return JSONResponse(body.model_dump(mode="json"), status_code=status.HTTP_202_ACCEPTED)
    return body


@router.get("/frames/{frame}/hull", response_class=Response,
            responses={200: {"content": {"image/png": {}}, "description": "the hull, red, over the target's image"}})
def hull(rig: RigKey, frame: Frame, services: ServicesDep, _: UserDep,
         target: Annotated[str, Query(description="camera to see the hull from")],
         size: Annotated[int, Query(ge=16, le=2048, description="longer side of the picture")] = 320) -> Response:
    from crossview.server.services.check_runner import hull_png

    manifest = services.rigs.manifest(rig)
    return Response(hull_png(services, manifest, frame, target, size), media_type="image/png")
