"""Request and response bodies: separate Create / Update / Read models (FastAPI template style)."""
from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from crossview.geometry import ROI

from crossview.server.api.schemas.names import RigName
from crossview.server.core.domain import ImageEntry, Manifest, MaskEntry, RigSummary


Finite = Annotated[float, Field(allow_inf_nan=False)]


class RoiModel(BaseModel):
    """Axis-aligned world box holding the subject."""

    model_config = ConfigDict(extra="forbid")
    min: Annotated[list[Finite], Field(min_length=3, max_length=3)]
    max: Annotated[list[Finite], Field(min_length=3, max_length=3)]

    def to_roi(self) -> ROI:
        return ROI(self.min, self.max)

    @classmethod
    def of(cls, roi: ROI | None) -> "RoiModel | None":
        return None if roi is None else cls(min=roi.min.tolist(), max=roi.max.tolist())


def _roi_ordered(roi: RoiModel | None) -> RoiModel | None:
    if roi is not None and any(not hi > lo for lo, hi in zip(roi.min, roi.max)):
        raise ValueError("max must exceed min on every axis")
    return roi


CheckedRoi = Annotated[RoiModel | None, AfterValidator(_roi_ordered)]


def _classes_checked(value: list[str] | None) -> list[str] | None:
    """A rig's ``classes`` by the library's rule (crossview/classes.py: names, distinct, at most
    MAX_CLASSES, none reserved); [] and null: one class."""
    from crossview.classes import check_classes

    return list(check_classes(value or None, "classes")) if value else value


ClassNames = Annotated[list[Annotated[str, Field(max_length=100)]] | None,
                       Field(max_length=8, description="the rig's subject classes, class id 1 first (each mask a "
                                                       "class map); null or []: one class"),
                       AfterValidator(_classes_checked)]


class RigCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: RigName
    roi: CheckedRoi = None
    classes: ClassNames = None


class RigUpdate(BaseModel):
    """PATCH: the fields given change; ``roi: null`` clears the ROI; ``classes`` changes only while
    the rig has no masks (a stored class map means the classes it was made with)."""

    model_config = ConfigDict(extra="forbid")
    name: RigName | None = None
    roi: CheckedRoi = None
    classes: ClassNames = None


class ClassRead(BaseModel):
    """One subject class of a rig: its id in the class maps, its name, its colour wherever it is shown."""

    id: int
    name: str
    color: str

    @staticmethod
    def of(classes: tuple[str, ...]) -> "list[ClassRead]":
        from crossview.classes import CLASS_COLORS

        return [ClassRead(id=k + 1, name=name, color=CLASS_COLORS[k]) for k, name in enumerate(classes)]


class ManifestRef(BaseModel):
    version: int
    hash: str


class RigRead(BaseModel):
    id: int
    name: str
    created_at: datetime
    updated_at: datetime
    manifest: ManifestRef
    roi: RoiModel | None
    cameras: int
    frames: int
    images: int
    masks: int
    # The subject classes (a rig of several: its masks are class maps); [] for one class.
    classes: list[ClassRead] = []

    @classmethod
    def of(cls, rig: RigSummary) -> "RigRead":
        return cls(id=rig.id, name=rig.name, created_at=rig.created_at, updated_at=rig.updated_at,
                   manifest=ManifestRef(version=rig.manifest_version, hash=rig.manifest_hash),
                   roi=RoiModel.of(rig.roi), cameras=rig.cameras, frames=rig.frames, images=rig.images,
                   masks=rig.masks, classes=ClassRead.of(rig.classes))


class CameraRead(BaseModel):
    name: str
    width: int
    height: int
    K: list[list[float]]
    dist: list[float]
    R: list[list[float]]
    t: list[float]


class ImageRead(BaseModel):
    camera: str
    frame: int
    width: int
    height: int
    sha256: str
    url: str
    thumbnail_url: str

    @classmethod
    def of(cls, image: ImageEntry) -> "ImageRead":
        return cls(camera=image.camera, frame=image.frame, width=image.width, height=image.height,
                   sha256=image.sha256, url=f"/api/blobs/{image.sha256}",
                   thumbnail_url=f"/api/blobs/{image.thumbnail_sha256}")


class FrameRead(BaseModel):
    frame: int
    images: list[ImageRead]


class MaskRead(BaseModel):
    camera: str
    frame: int
    pixels: int
    source: str
    sha256: str
    url: str
    # The view's ignored pixels (0/255 PNG, 255 = no loss or metric counts the pixel): their
    # count, blob and URL, or null where every pixel counts (docs/service.md "Ignored pixels").
    ignore_pixels: int | None = None
    ignore_sha256: str | None = None
    ignore_url: str | None = None

    @classmethod
    def of(cls, mask: MaskEntry) -> "MaskRead":
        ignore = mask.ignore_sha256
        return cls(camera=mask.camera, frame=mask.frame, pixels=mask.pixels, source=mask.source,
                   sha256=mask.sha256, url=f"/api/blobs/{mask.sha256}", ignore_pixels=mask.ignore_pixels,
                   ignore_sha256=ignore, ignore_url=f"/api/blobs/{ignore}" if ignore else None)


class MaskPlanRead(BaseModel):
    """A mask upload's dry run: one file (or one image of an export) and what it maps to."""

    file: str
    verdict: Literal["mask", "unlabeled", "skipped"]
    camera: str | None
    frame: int | None
    reason: str
    # A rig of several classes: each class's pixels in the mask, and the pixels a later shape of
    # another class painted over (docs/labeling.md "Several classes"); absent for one class.
    class_pixels: dict[str, int] | None = None
    overlaps: int | None = None


class ManifestVersionRead(BaseModel):
    version: int
    hash: str
    change: str
    created_at: datetime | None


class ManifestRead(BaseModel):
    """One version of a rig, everything a worker needs to materialize a rig folder."""

    rig_id: int
    version: int
    hash: str
    change: str
    created_at: datetime | None
    roi: RoiModel | None
    cameras: list[CameraRead]
    images: list[ImageRead]
    masks: list[MaskRead]
    classes: list[ClassRead] = []  # [] for one class; else each mask blob is a class map

    @classmethod
    def of(cls, m: Manifest) -> "ManifestRead":
        return cls(rig_id=m.rig_id, version=m.version, hash=m.hash, change=m.change, created_at=m.created_at,
                   roi=RoiModel.of(m.roi), cameras=[CameraRead(**c.to_dict()) for c in m.cameras],
                   images=[ImageRead.of(i) for i in m.images], masks=[MaskRead.of(k) for k in m.masks],
                   classes=ClassRead.of(m.classes))


class ManifestChangeRead(BaseModel):
    """What a write answers: the rig's manifest after it."""

    version: int
    hash: str
    change: str
    cameras: int
    images: int
    masks: int

    @classmethod
    def of(cls, m: Manifest) -> "ManifestChangeRead":
        return cls(version=m.version, hash=m.hash, change=m.change, cameras=len(m.cameras), images=len(m.images),
                   masks=len(m.masks))


class RoiEstimateRead(BaseModel):
    roi: RoiModel
    frame: int | None
    applied: bool
    manifest: ManifestRef


class ViewCheckRead(BaseModel):
    camera: str
    mask_pixels: int
    cover: float | None
    excess: float
    passed: bool
    verdict: str
    culprit: str | None
    cover_without_culprit: float | None


class CheckRead(BaseModel):
    """``state`` queued/running (HTTP 202, with progress ``done`` of ``total`` views), done or failed."""

    manifest: ManifestRef
    frame: int
    state: str
    done: int
    total: int
    passed: bool | None = None
    size: list[int] | None = None
    threshold: float | None = None
    views: list[ViewCheckRead] | None = None
    error: str | None = None


class RigInUse(BaseModel):
    message: str
    runs: list[int]


def finite_or_none(value: Any) -> Any:
    return None if isinstance(value, float) and not math.isfinite(value) else value
