"""Rigs: create, list, read, rename / set the ROI, delete; calibration, cameras, ROI estimate, manifests."""
from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, File, Query, Response, UploadFile, status

from crossview.formats.readers import FORMATS

from crossview.server.api.deps import ServicesDep, TokenDep, UserDep
from crossview.server.services.ingest import Upload, replace_calibration, set_classes, set_roi
from crossview.server.api.errors import ERRORS
from crossview.server.api.schemas.bounds import Frame, RigKey, Version
from crossview.server.api.schemas.rigs import (CameraRead, ManifestChangeRead, ManifestRead, ManifestRef, ManifestVersionRead,
                            RigCreate, RigRead, RigUpdate, RoiEstimateRead, RoiModel)

router = APIRouter(prefix="/api", tags=["rigs"], responses=ERRORS)
CalibrationFormat = Literal[("auto",) + FORMATS]


@router.post("/rigs", response_model=RigRead, status_code=status.HTTP_201_CREATED)
def create_rig(body: RigCreate, services: ServicesDep, _: UserDep) -> RigRead:
    return RigRead.of(services.rigs.create(body.name, body.roi.to_roi() if body.roi else None,
                                           tuple(body.classes or ())))


@router.get("/rigs", response_model=list[RigRead])
def list_rigs(services: ServicesDep, _: UserDep) -> list[RigRead]:
    return [RigRead.of(r) for r in services.rigs.list()]


@router.get("/rigs/{rig}", response_model=RigRead)
def read_rig(rig: RigKey, services: ServicesDep, _: UserDep) -> RigRead:
    return RigRead.of(services.rigs.get(rig))


@router.patch("/rigs/{rig}", response_model=RigRead)
def update_rig(rig: RigKey, body: RigUpdate, services: ServicesDep, _: UserDep) -> RigRead:
    current = services.rigs.get(rig)
    if "roi" in body.model_fields_set:
        set_roi(services, current.id, body.roi.to_roi() if body.roi else None)
    if "classes" in body.model_fields_set:
        set_classes(services, current.id, tuple(body.classes or ()))
    if body.name is not None and body.name != current.name:
        services.rigs.rename(current.id, body.name)
    return RigRead.of(services.rigs.get(current.id))


@router.delete("/rigs/{rig}", status_code=status.HTTP_204_NO_CONTENT,
               responses={409: {"description": "runs use the rig: detail lists them"}})
def delete_rig(rig: RigKey, services: ServicesDep, _: UserDep) -> Response:
    services.rigs.delete(rig)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post("/rigs/{rig}/calibration", response_model=ManifestChangeRead)
def upload_calibration(rig: RigKey, services: ServicesDep, _: UserDep,
                       files: Annotated[list[UploadFile], File(description="one calibration file; COLMAP: "
                                                               "cameras.txt and images.txt")],
                       format: Annotated[CalibrationFormat, Query(description="calibration format; "
                                                                          "auto detects it")] = "auto",
                       width: Annotated[int | None, Query(gt=0, le=100_000)] = None,
                       height: Annotated[int | None, Query(gt=0, le=100_000)] = None) -> ManifestChangeRead:
    """Replace the rig's cameras with those of one calibration (any format of docs/calibration-formats.md)."""
    options = {k: v for k, v in {"width": width, "height": height}.items() if v is not None}
    manifest = replace_calibration(services, rig, [Upload(f.filename, f.file) for f in files], format, options)
    return ManifestChangeRead.of(manifest)


@router.get("/rigs/{rig}/cameras", response_model=list[CameraRead])
def list_cameras(rig: RigKey, services: ServicesDep, _: UserDep) -> list[CameraRead]:
    return [CameraRead(**c.to_dict()) for c in services.rigs.manifest(rig).cameras]


@router.post("/rigs/{rig}/roi/estimate", response_model=RoiEstimateRead)
def estimate_roi(rig: RigKey, services: ServicesDep, _: UserDep,
                 frame: Annotated[Frame | None, Query(description="default: the first frame with masks "
                                                    "of two or more cameras")] = None,
                 apply: Annotated[bool, Query(description="also set it as the rig's ROI")] = True) -> RoiEstimateRead:
    """The bounding box of the masks' visual hull (as ``crossview import`` estimates it)."""
    from crossview.server.services.check_runner import default_frame, estimate_manifest_roi

    manifest = services.rigs.manifest(rig)
    frame = default_frame(manifest, "frame") if frame is None else frame
    roi = estimate_manifest_roi(services, manifest, frame)
    if apply:
        manifest = set_roi(services, manifest.rig_id, roi)
    return RoiEstimateRead(roi=RoiModel.of(roi), frame=frame, applied=apply,
                           manifest=ManifestRef(version=manifest.version, hash=manifest.hash))


@router.get("/rigs/{rig}/manifest", response_model=ManifestRead)
def read_manifest(rig: RigKey, services: ServicesDep, _: TokenDep,
                  version: Annotated[Version | None, Query(description="default: the latest")] = None
                  ) -> ManifestRead:
    return ManifestRead.of(services.rigs.manifest(rig, version))


@router.get("/rigs/{rig}/manifests", response_model=list[ManifestVersionRead])
def list_manifests(rig: RigKey, services: ServicesDep, _: UserDep) -> list[ManifestVersionRead]:
    """The rig's history: every version, oldest first, with what changed."""
    return [ManifestVersionRead(version=v, hash=h, change=c, created_at=t) for v, h, c, t in
            services.rigs.versions(rig)]


@router.get("/manifests/{digest}", response_model=ManifestRead)
def read_manifest_by_hash(digest: str, services: ServicesDep, _: TokenDep) -> ManifestRead:
    """A manifest by its hash (what a run names); workers read it too."""
    return ManifestRead.of(services.rigs.manifest_by_hash(digest))
