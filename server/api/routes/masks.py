"""Masks: PNG (one camera and frame per file) or COCO JSON (RLE or polygons, as CVAT and Label
Studio export), each mapped to a camera and frame; a mask's size must be its image's. A PNG with
``kind`` ``ignore`` is the view's ignored pixels (docs/service.md "Ignored pixels")."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Form, UploadFile

from crossview.server.api.deps import ServicesDep, UserDep
from crossview.server.services.ingest import Upload, add_masks, delete_mask
from crossview.server.api.errors import ERRORS
from crossview.server.api.schemas.bounds import Frame, RigKey
from crossview.server.api.schemas.names import Name
from crossview.server.api.schemas.rigs import ManifestChangeRead, MaskRead

router = APIRouter(prefix="/api/rigs/{rig}", tags=["masks"], responses=ERRORS)


@router.post("/masks", response_model=ManifestChangeRead)
def upload_masks(rig: RigKey, services: ServicesDep, _: UserDep,
                 files: Annotated[list[UploadFile], File(description="PNG masks (nonzero = subject) and/or COCO "
                                                         "JSON files whose images are named <camera>/<frame>.<ext>")],
                 camera: Annotated[list[str], Form(description="the camera of each PNG, in order")] = [],
                 frame: Annotated[list[int], Form(description="the frame of each PNG, in order")] = [],
                 kind: Annotated[list[str], Form(description="none (every file a mask) or one per file: 'mask', "
                                                 "or 'ignore' for a PNG of the view's ignored pixels (nonzero = "
                                                 "counted by no loss or metric), beside its mask")] = [],
                 ) -> ManifestChangeRead:
    uploads = [Upload(f.filename, f.file) for f in files]
    return ManifestChangeRead.of(add_masks(services, rig, uploads, camera, frame, kind))


@router.get("/masks", response_model=list[MaskRead])
def list_masks(rig: RigKey, services: ServicesDep, _: UserDep) -> list[MaskRead]:
    return [MaskRead.of(m) for m in services.rigs.manifest(rig).masks]


@router.delete("/masks/{camera}/{frame}", response_model=ManifestChangeRead)
def remove_mask(rig: RigKey, camera: Name, frame: Frame, services: ServicesDep, _: UserDep) -> ManifestChangeRead:
    return ManifestChangeRead.of(delete_mask(services, rig, camera, frame))
