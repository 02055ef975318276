"""Masks: PNG (one camera and frame per file, or mapped by name_pattern) or COCO JSON (RLE or
polygons, as cocodataset.org documents it), each mapped to a camera and frame through
crossview.masks, the library's one mask-format module; a mask's size must be its image's. A dry
run answers what each file maps to, or why it is skipped, and stores nothing. A PNG with
``kind`` ``ignore`` is the view's ignored pixels (docs/service.md "Ignored pixels")."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Form, UploadFile

from crossview.server.api.deps import ServicesDep, UserDep
from crossview.server.services.ingest import MaskOptions, Upload, add_masks, delete_mask
from crossview.server.api.errors import ERRORS
from crossview.server.api.schemas.bounds import Frame, RigKey
from crossview.server.api.schemas.names import Name
from crossview.server.api.schemas.rigs import ManifestChangeRead, MaskPlanRead, MaskRead

router = APIRouter(prefix="/api/rigs/{rig}", tags=["masks"], responses=ERRORS)


@router.post("/masks", response_model=ManifestChangeRead | list[MaskPlanRead])
def upload_masks(rig: RigKey, services: ServicesDep, _: UserDep,
                 files: Annotated[list[UploadFile], File(description="PNG masks (nonzero = subject; palette PNGs: "
                                                         "255 is void, the category's index the subject), COCO "
                                                         "JSON files whose images are named <camera>/<frame>.<ext> "
                                                         "or <camera>/frame_<frame>.<ext>, and a labelmap.txt "
                                                         "naming palette indices")],
                 camera: Annotated[list[str], Form(description="the camera of each PNG, in order")] = [],
                 frame: Annotated[list[int], Form(description="the frame of each PNG, in order")] = [],
                 kind: Annotated[list[str], Form(description="none (every file a mask) or one per file: 'mask', "
                                                 "or 'ignore' for a PNG of the view's ignored pixels (nonzero = "
                                                 "counted by no loss or metric), beside its mask")] = [],
                 category: Annotated[str | None, Form(max_length=256, description="the subject's category (COCO "
                                                      "category name, palette index or label map name); default: "
                                                      "the only one")] = None,
                 empty_means_no_subject: Annotated[bool, Form(description="an image listed without annotations "
                                                              "is an empty mask (default: unlabeled, no mask)")]
                 = False,
                 name_pattern: Annotated[str | None, Form(max_length=200, description="maps file names to views, "
                                                          "e.g. '{camera}/frame_{frame}.png' (everything but the "
                                                          "placeholders literal)")] = None,
                 export_camera: Annotated[str | None, Form(max_length=100, description="the camera of an "
                                                           "export whose images are named by frame alone (a CVAT "
                                                           "video task of one camera: frame_000012.PNG)")] = None,
                 class_map: Annotated[list[str], Form(description="a rig of several classes: 'category=class' "
                                                      "(or =void) for each export category or label map name "
                                                      "that is not a class of the rig; a category that is "
                                                      "neither is refused, naming it")] = [],
                 dry_run: Annotated[bool, Form(description="answer what each file maps to, or why it is "
                                               "skipped (a rig of classes: each class's pixels and the "
                                               "overlapped ones); store nothing")] = False,
                 ) -> ManifestChangeRead | list[MaskPlanRead]:
    from crossview.masks.class_ids import parse_class_map
    from crossview.server.core.domain import Invalid

    try:
        parsed = parse_class_map(class_map, "class_map")
    except ValueError as exc:
        raise Invalid(str(exc)) from None
    uploads = [Upload(f.filename, f.file) for f in files]
    options = MaskOptions(category, empty_means_no_subject, name_pattern, export_camera, parsed)
    result = add_masks(services, rig, uploads, camera, frame, kind, options, dry_run=dry_run)
    if dry_run:  # class_pixels and overlaps only for a rig of classes: a one-class answer is as it was
        from fastapi.responses import JSONResponse

        return JSONResponse([MaskPlanRead(**plan.report()).model_dump(
            mode="json", exclude=None if plan.class_pixels is not None else {"class_pixels", "overlaps"})
            for plan in result])
    return ManifestChangeRead.of(result)


@router.get("/masks", response_model=list[MaskRead])
def list_masks(rig: RigKey, services: ServicesDep, _: UserDep) -> list[MaskRead]:
    return [MaskRead.of(m) for m in services.rigs.manifest(rig).masks]


@router.delete("/masks/{camera}/{frame}", response_model=ManifestChangeRead)
def remove_mask(rig: RigKey, camera: Name, frame: Frame, services: ServicesDep, _: UserDep) -> ManifestChangeRead:
    return ManifestChangeRead.of(delete_mask(services, rig, camera, frame))
