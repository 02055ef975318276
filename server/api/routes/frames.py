"""Frames: images per camera and frame index, uploaded as images or decoded from videos."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Form, Query, Response, UploadFile, status

from crossview.server.api.deps import ServicesDep, UserDep
from crossview.server.services.ingest import Upload, add_frames, add_videos, delete_frame
from crossview.server.api.errors import ERRORS
from crossview.server.api.schemas.bounds import Count, Frame, RigKey
from crossview.server.api.schemas.rigs import FrameRead, ImageRead, ManifestChangeRead

router = APIRouter(prefix="/api/rigs/{rig}", tags=["frames"], responses=ERRORS)


@router.post("/frames", response_model=ManifestChangeRead)
def upload_frames(rig: RigKey, services: ServicesDep, _: UserDep,
                  files: Annotated[list[UploadFile], File(description="PNG or JPEG images (checked by content)")],
                  camera: Annotated[list[str], Form(description="the camera of each file, in order")],
                  frame: Annotated[list[int], Form(description="the frame index of each file, in order")]
                  ) -> ManifestChangeRead:
    """Add images (or replace those at the same camera and frame); one new manifest for all."""
    uploads = [Upload(f.filename, f.file) for f in files]
    return ManifestChangeRead.of(add_frames(services, rig, uploads, camera, frame))


@router.post("/videos", response_model=ManifestChangeRead)
def upload_videos(rig: RigKey, services: ServicesDep, _: UserDep,
                  files: Annotated[list[UploadFile], File(description="one video per camera (any container "
                                                          "OpenCV decodes)")],
                  camera: Annotated[list[str], Form(description="the camera of each video, in order")],
                  offset: Annotated[list[Frame], Form(description="per video: the video frame that is rig frame "
                                                    "first_frame (synchronization); default 0")] = [],
                  stride: Annotated[int, Form(ge=1, le=10_000, description="keep every stride-th frame")] = 1,
                  first_frame: Annotated[int, Form(ge=0, le=10_000_000)] = 0,
                  max_frames: Annotated[int | None, Form(ge=1, le=1_000_000)] = None) -> ManifestChangeRead:
    """Decode videos into frames: rig frame ``first_frame + k`` is video frame ``offset + k * stride``."""
    uploads = [Upload(f.filename, f.file) for f in files]
    return ManifestChangeRead.of(add_videos(services, rig, uploads, camera, offset, stride, first_frame,
                                            max_frames))


@router.get("/frames", response_model=list[FrameRead])
def list_frames(rig: RigKey, services: ServicesDep, _: UserDep,
                offset: Count = 0,
                limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> list[FrameRead]:
    """Frames in order, each with its images (full size and thumbnail URLs)."""
    manifest = services.rigs.manifest(rig)
    frames = manifest.frames[offset:offset + limit]
    by_frame: dict[int, list[ImageRead]] = {f: [] for f in frames}
    for image in manifest.images:
        if image.frame in by_frame:
            by_frame[image.frame].append(ImageRead.of(image))
    return [FrameRead(frame=f, images=images) for f, images in by_frame.items()]


@router.delete("/frames/{frame}", response_model=ManifestChangeRead)
def remove_frame(rig: RigKey, frame: Frame, services: ServicesDep, _: UserDep) -> ManifestChangeRead:
    """Delete a frame's images and masks (a new manifest; older ones keep them)."""
    return ManifestChangeRead.of(delete_frame(services, rig, frame))
