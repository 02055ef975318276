"""What the rig endpoints do with an upload: validate everything, stage the blobs, then commit
one new manifest. Nothing is written before every part of the request has been checked, and the
commit is one transaction with its blobs (server/store/rigs.py), so a refused request leaves
the store as it was."""
from __future__ import annotations

import dataclasses
import functools
import os
import shutil
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import BinaryIO, Sequence

import numpy as np

from crossview.errors import CalibrationError, CrossviewError, MaskFormatError
from crossview.geometry import Camera, ROI
from crossview.masks.mapping import (MASK, Planned, check_class_options, described, duplicates, plan_export,
                                     plan_named, skip)
from crossview.masks.naming import NamePattern
from crossview.masks.png import LABELMAP, decode_mask as decode_mask_file, read_labelmap
from crossview.masks.readers import detect_format, is_export, read_export
from crossview.masks.types import ViewMask
from crossview.names import frame_error, name_error

from crossview.server.store.blobs import StagedBlob
from crossview.server.core.domain import ImageEntry, Invalid, Manifest, MaskEntry, NotFound
from crossview.server.services.images import (check_file_name, decode_image, decode_mask, encode_mask_png, encode_png,
                                    mask_header, stored_image, thumbnail_jpeg)
from crossview.server.services.container import Services
from crossview.server.store.rigs import KEEP, ManifestChange, ManifestRace

# A change validated against version n and refused because n+1 landed meanwhile is validated
# and committed again on the new version, this many times before the 409 reaches the client.
RACE_RETRIES = 5
# Enough of a file to tell COCO JSON from a PNG and to read a PNG's IHDR chunk.
HEAD_BYTES = 1024


@dataclass
class Upload:
    """One uploaded file: its client-side name (only read, never a path) and its content."""

    filename: str | None
    file: BinaryIO


def retrying_races(fn):
    """Run ``fn(services, rig, uploads, ...)`` again from the top when another change won the race."""
    @functools.wraps(fn)
    def wrapper(services, rig, *args, **kwargs):
        uploads = args[0] if args and isinstance(args[0], (list, tuple)) else ()
        for attempt in range(RACE_RETRIES + 1):
            try:
                return fn(services, rig, *args, **kwargs)
            except ManifestRace:
                if attempt == RACE_RETRIES:
                    raise
                for upload in uploads:
                    if isinstance(upload, Upload):
                        upload.file.seek(0)
    return wrapper


def read_whole(file: BinaryIO) -> bytes:
    """A whole uploaded file as one allocation (``read()`` after a peek joins two copies)."""
    file.seek(0, os.SEEK_END)
    size = file.tell()
    file.seek(0)
    return file.read(size)


def _discard(staged: Sequence[StagedBlob]) -> None:
    for blob in staged:
        blob.discard()


# ------------------------------------------------------------------------------ calibration
def stand_in_name(name: str, k: int) -> str:
    """The name a calibration upload is written under: chosen here, never the client's, but telling
    the format detection (crossview.formats.readers.detect_format) what the client's name told it."""
    lower = name.lower()
    suffix = Path(lower).suffix if Path(lower).suffix in (".json", ".txt", ".yaml", ".yml", ".xml") else ""
    if lower in ("rig.json", "cameras.txt", "images.txt", "transforms.json"):
        return lower
    if lower.startswith("transforms") and suffix == ".json":
        return f"transforms_{k}.json"
    if lower.startswith("calibration_") and suffix == ".json":
        return f"calibration_{k}.json"
    if lower.endswith("_par.txt"):
        return f"upload{k}_par.txt"
    return f"upload{k}{suffix}"


def read_uploaded_calibration(services: Services, uploads: Sequence[Upload], format: str,
                              options: dict) -> "object":
    """The Rig of one calibration upload (several files for COLMAP's cameras.txt + images.txt)."""
    from crossview.formats.readers import read_calibration

    if not uploads:
        raise Invalid("files: no calibration file uploaded")
    tmp = Path(tempfile.mkdtemp(prefix="calibration-", dir=services.blobs.tmp))
    try:
        names: dict[str, str] = {}  # stand-in -> the client's name, for messages
        for k, upload in enumerate(uploads):
            given = check_file_name(upload.filename, f"files[{k}]") or f"files[{k}]"
            name = stand_in_name(given, k)
            if name in names:
                raise Invalid(f"files[{k}]: file name {given!r} is given twice")
            names[name] = given
            with open(tmp / name, "wb") as out:
                shutil.copyfileobj(upload.file, out, 1 << 20)
        target = tmp if len(names) > 1 else tmp / next(iter(names))
        try:
            return read_calibration(target, format=format, **options)
        except CalibrationError as exc:
            raise Invalid(_client_names(str(exc), tmp, names)) from None
        except (CrossviewError, ValueError, KeyError, TypeError, IndexError, UnicodeDecodeError,
                OverflowError) as exc:
            raise Invalid(f"calibration: {_client_names(str(exc), tmp, names)}") from None
        except RecursionError:  # JSON nested deeper than the parser goes (no JSONDecodeError)
            raise Invalid(f"calibration: {', '.join(names.values())}: nested too deeply") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _client_names(message: str, tmp: Path, names: dict[str, str]) -> str:
    """A reader's message with our temporary paths put back as the client's file names."""
    for stand_in, given in names.items():
        message = message.replace(f"{tmp}{os.sep}{stand_in}", given)
    return message.replace(str(tmp), "<upload>")


@retrying_races
def replace_calibration(services: Services, rig, uploads: Sequence[Upload], format: str,
                        options: dict) -> Manifest:
    calibration = read_uploaded_calibration(services, uploads, format, options)
    base = services.rigs.manifest(rig)
    new_names = {c.name for c in calibration.cameras}
    for cam in base.cameras:
        count = sum(1 for i in base.images if i.camera == cam.name)
        if cam.name not in new_names and count:
            raise Invalid(f"calibration: camera {cam.name!r} has {count} image(s) in the rig and is not in the "
                          f"new calibration; delete its frames first")
    for cam in calibration.cameras:
        sizes = {(i.width, i.height) for i in base.images if i.camera == cam.name}
        if sizes and sizes != {(cam.width, cam.height)}:
            (w, h), = sizes
            raise Invalid(f"calibration: camera {cam.name!r} is {cam.width}x{cam.height} in the new calibration, "
                          f"its images in the rig are {w}x{h}")
    roi = calibration.roi if calibration.roi is not None else KEEP
    # A rig.json that names its classes sets them; a calibration without (every other format)
    # keeps the rig's.
    classes = KEEP
    if calibration.classes:
        check_classes_change(base, calibration.classes, "calibration: classes")
        classes = calibration.classes
    change = ManifestChange(f"calibration: {len(calibration.cameras)} camera(s)", cameras=calibration.cameras,
                            roi=roi, classes=classes)
    return services.rigs.commit(rig, base.version, change)


def check_classes_change(base: Manifest, classes: Sequence[str], field: str = "classes") -> None:
    """Refuse (Invalid naming ``field``) new classes while the rig holds masks: a stored class map
    means the classes it was made with (delete the masks, or keep the classes)."""
    if tuple(classes) != base.classes and base.masks:
        now = ", ".join(base.classes) or "one class"
        raise Invalid(f"{field}: the rig has {len(base.masks)} mask(s) made for its classes ({now}); "
                      f"delete them before changing the classes to {', '.join(classes) or 'one class'}")


@retrying_races
def set_classes(services: Services, rig, classes: Sequence[str]) -> Manifest:
    """The rig's subject classes (() one class), refused while it holds masks of others."""
    base = services.rigs.manifest(rig)
    check_classes_change(base, classes)
    return services.rigs.commit(rig, base.version, ManifestChange("classes", classes=tuple(classes)))


# ------------------------------------------------------------------------------ frames
def _image_entry(services: Services, camera: Camera, frame: int, rgb: np.ndarray, original: bytes | None,
                 media_type: str, staged: list[StagedBlob]) -> ImageEntry:
    blob = services.blobs.stage_bytes(original, media_type) if original is not None else \
        services.blobs.stage_bytes(encode_png(rgb[:, :, ::-1]), "image/png")
    thumb = services.blobs.stage_bytes(thumbnail_jpeg(rgb, services.settings.thumbnail_px), "image/jpeg")
    staged += [blob, thumb]
    return ImageEntry(camera.name, frame, blob.sha256, thumb.sha256, camera.width, camera.height)


def _camera_for(manifest: Manifest, name: str, what: str) -> Camera:
    camera = manifest.camera(name)
    if camera is None:
        known = ", ".join(c.name for c in manifest.cameras[:8]) or "none: upload a calibration first"
        raise Invalid(f"{what}: the rig has no camera {name!r} (cameras: {known})")
    return camera


def _fits_camera(camera: Camera, what: str):
    """The size check ``decode_image`` runs on an image's header, before decoding it."""
    def fits(header) -> None:
        if (header.width, header.height) != (camera.width, camera.height):
            raise Invalid(f"{what}: image is {header.width}x{header.height}, camera {camera.name!r} is calibrated at "
                          f"{camera.width}x{camera.height}")
    return fits


def check_views(cameras: Sequence[str], frames: Sequence[int] = ()) -> None:
    """Each ``camera`` field a name and each ``frame`` field a frame index (crossview.names), before
    any file of the request is read: 422 naming the field (``camera[2]: '../x' is not a name ...``)."""
    for k, camera in enumerate(cameras):
        error = name_error(camera)
        if error is not None:
            raise Invalid(f"camera[{k}]: {error}")
    for k, frame in enumerate(frames):
        error = frame_error(frame)
        if error is not None:
            raise Invalid(f"frame[{k}]: {error}")


def _check_pairs(uploads: Sequence, cameras: Sequence[str], frames: Sequence[int]) -> None:
    if len(cameras) != len(uploads) or len(frames) != len(uploads):
        raise Invalid(f"camera, frame: give one camera and one frame per file ({len(uploads)} file(s), "
                      f"{len(cameras)} camera(s), {len(frames)} frame(s))")
    check_views(cameras, frames)
    seen = set()
    for k, key in enumerate(zip(cameras, frames)):
        if key in seen:
            raise Invalid(f"files[{k}]: camera {key[0]!r} frame {key[1]} is given twice")
        seen.add(key)


@retrying_races
def add_frames(services: Services, rig, uploads: Sequence[Upload], cameras: Sequence[str],
               frames: Sequence[int]) -> Manifest:
    """Images, each for a camera and frame (replacing the image there, if any)."""
    if not uploads:
        raise Invalid("files: no image uploaded")
    _check_pairs(uploads, cameras, frames)
    base = services.rigs.manifest(rig)
    limit = services.settings.max_image_pixels
    staged: list[StagedBlob] = []
    try:
        entries = []
        for k, (upload, name, frame) in enumerate(zip(uploads, cameras, frames)):
            what = f"files[{k}] ({check_file_name(upload.filename, f'files[{k}]') or 'unnamed'})"
            camera = _camera_for(base, name, f"camera[{k}]")
            data = upload.file.read()
            header, rgb = decode_image(data, limit, what, _fits_camera(camera, what))
            entries.append(_image_entry(services, camera, frame, rgb, stored_image(data, header, rgb, what),
                                        header.media_type, staged))
        change = ManifestChange(f"frames: {len(entries)} image(s)", set_images=entries)
        return services.rigs.commit(rig, base.version, change, staged)
    finally:
        _discard(staged)


@retrying_races
def add_videos(services: Services, rig, uploads: Sequence[Upload], cameras: Sequence[str],
               offsets: Sequence[int], stride: int, first_frame: int, max_frames: int | None) -> Manifest:
    """One video per camera, decoded with OpenCV frame by frame (never whole in memory).

    Rig frame ``first_frame + k`` of camera c is the video's frame ``offset_c + k * stride``. A
    video adds at most ``max_video_frames`` frames (``max_frames`` chooses fewer; a video with
    more to keep is refused), and every decoded frame must be the size its header said.
    """
    import cv2

    cap = services.settings.max_video_frames
    if max_frames is not None and max_frames > cap:
        raise Invalid(f"max_frames: at most {cap} frames per video (CROSSVIEW_MAX_VIDEO_FRAMES), got {max_frames}")
    if not uploads:
        raise Invalid("files: no video uploaded")
    if len(cameras) != len(uploads):
        raise Invalid(f"camera: give one camera per video ({len(uploads)} video(s), {len(cameras)} camera(s))")
    check_views(cameras)
    if len(set(cameras)) != len(cameras):
        raise Invalid("camera: a camera is given twice")
    offsets = list(offsets) or [0] * len(uploads)
    if len(offsets) != len(uploads) or any(o < 0 for o in offsets):
        raise Invalid("offset: give one offset >= 0 per video, or none")
    base = services.rigs.manifest(rig)
    limit = services.settings.max_image_pixels
    staged: list[StagedBlob] = []
    entries = []
    work = Path(tempfile.mkdtemp(prefix="video-", dir=services.blobs.tmp))
    try:
        for k, (upload, name, offset) in enumerate(zip(uploads, cameras, offsets)):
            what = f"files[{k}] ({check_file_name(upload.filename, f'files[{k}]') or 'unnamed'})"
            camera = _camera_for(base, name, f"camera[{k}]")
            path = work / f"video-{k}"
            with open(path, "wb") as out:
                shutil.copyfileobj(upload.file, out, 1 << 20)
            capture = cv2.VideoCapture(str(path))
            try:
                if not capture.isOpened():
                    raise Invalid(f"{what}: OpenCV cannot decode this video")
                w = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
                h = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
                if w * h > limit:
                    raise Invalid(f"{what}: video frames are {w}x{h}, over the limit of {limit} pixels")
                if (w, h) != (camera.width, camera.height):
                    raise Invalid(f"{what}: video is {w}x{h}, camera {name!r} is calibrated at "
                                  f"{camera.width}x{camera.height}")
                index = kept = 0
                while True:
                    if index < offset or (index - offset) % stride:  # a frame to skip
                        if not capture.grab():
                            break
                    elif kept == (max_frames or cap):
                        if max_frames is None and capture.grab():
                            raise Invalid(f"{what}: the video has more than {cap} frames to keep "
                                          f"(CROSSVIEW_MAX_VIDEO_FRAMES); choose them with max_frames, stride "
                                          f"and offset")
                        break
                    else:
                        ok, bgr = capture.read()
                        if not ok:
                            break
                        if bgr.shape[:2] != (h, w):
                            raise Invalid(f"{what}: video frame {index} is {bgr.shape[1]}x{bgr.shape[0]}, its "
                                          f"header says {w}x{h}")
                        entries.append(_image_entry(services, camera, first_frame + kept, bgr[:, :, ::-1], None,
                                                    "image/png", staged))
                        kept += 1
                    index += 1
                if kept == 0:
                    raise Invalid(f"{what}: no frame decoded at offset {offset}")
            finally:
                capture.release()
                path.unlink(missing_ok=True)
        change = ManifestChange(f"videos: {len(entries)} image(s) from {len(uploads)} video(s)", set_images=entries)
        return services.rigs.commit(rig, base.version, change, staged)
    finally:
        _discard(staged)
        shutil.rmtree(work, ignore_errors=True)


@retrying_races
def delete_frame(services: Services, rig, frame: int) -> Manifest:
    base = services.rigs.manifest(rig)
    images = [(i.camera, i.frame) for i in base.images if i.frame == frame]
    if not images:
        raise NotFound(f"frame: the rig has no frame {frame}")
    masks = [(m.camera, m.frame) for m in base.masks if m.frame == frame]
    return services.rigs.commit(rig, base.version, ManifestChange(f"frames: deleted frame {frame}",
                                                                  drop_images=images, drop_masks=masks))


# ------------------------------------------------------------------------------ masks
def _rig_refusal(base: Manifest, plan: Planned) -> str | None:
    """Why a planned mask does not fit the rig (it needs the image of its camera and frame, and
    that image's size), or None."""
    if base.camera(plan.camera) is None:
        known = ", ".join(c.name for c in base.cameras[:8]) or "none: upload a calibration first"
        return f"the rig has no camera {plan.camera!r} (cameras: {known})"
    image = base.image(plan.camera, plan.frame)
    if image is None:
        return f"the rig has no image of camera {plan.camera!r} at frame {plan.frame}; upload the frame first"
    if (plan.height, plan.width) != (image.height, image.width):
        return (f"mask is {plan.width}x{plan.height}, the image of camera {plan.camera!r} frame {plan.frame} is "
                f"{image.width}x{image.height}")
    return None


def _png_view(upload: Upload, limit: int, what: str, category: str | None, labels: list,
              classes: tuple[str, ...] = (), class_map: dict | None = None) -> ViewMask:
    data = read_whole(upload.file)
    mask_header(data, limit, what)
    return decode_mask_file(data, what, category=category, labels=labels or None, classes=classes,
                            class_map=class_map)


def plan_masks(services: Services, base: Manifest, uploads: Sequence[Upload], cameras: Sequence[str],
               frames: Sequence[int], options: MaskOptions, strict: bool) -> list[Planned]:
    """Every mask of the request planned (crossview.masks.mapping) and matched to the rig, from
    PNG headers and export records alone: nothing is decoded. ``strict``: a record that maps to
    no view of the rig is refused (a real upload); otherwise it is listed as skipped (a dry run)."""
    limit = services.settings.max_image_pixels
    pattern = NamePattern.compile(options.name_pattern, "name_pattern") if options.name_pattern else None
    if options.export_camera is not None and name_error(options.export_camera) is not None:
        raise Invalid(f"export_camera: {name_error(options.export_camera)}")
    check_class_options(base.classes, options.category, options.class_map or {})
    plans: list[Planned] = []
    pngs = []
    labels: list = []  # a labelmap.txt among the files names the palette PNGs' indices
    for k, upload in enumerate(uploads):
        file_name = check_file_name(upload.filename, f"files[{k}]")
        what = f"files[{k}] ({file_name or 'unnamed'})"
        head = upload.file.read(HEAD_BYTES)
        upload.file.seek(0)
        if file_name.lower() == LABELMAP:
            labels[:] = read_labelmap(read_whole(upload.file).decode("utf-8", "replace"), what)
        elif is_export(head):
            images = read_export(read_whole(upload.file), what, max_pixels=limit,
                                 max_parse_bytes=services.settings.max_coco_parse_bytes)
            plans += plan_export(images, what, detect_format(head) or "coco", category=options.category,
                                 empty_means_no_subject=options.empty_means_no_subject, pattern=pattern,
                                 prefix=options.export_camera or "",
                                 strict=strict, classes=base.classes, class_map=options.class_map)
        else:
            pngs.append((k, what, file_name, mask_header(head, limit, what), upload))
    by_name = bool(pngs) and pattern is not None and not cameras and not frames
    if not by_name and (len(cameras) != len(pngs) or len(frames) != len(pngs)):
        raise Invalid(f"camera, frame: give one camera and one frame per PNG mask ({len(pngs)} PNG(s), "
                      f"{len(cameras)} camera(s), {len(frames)} frame(s)), or a name_pattern that maps their file "
                      f"names; COCO files name theirs")
    for i, (k, what, file_name, header, upload) in enumerate(pngs):
        plan = Planned(what, MASK, height=header.height, width=header.width, source="png",
                       decode=functools.partial(_png_view, upload, limit, what, options.category, labels,
                                                base.classes, options.class_map))
        plans.append(plan_named(plan, file_name, pattern, strict, field="file name") if by_name
                     else replace(plan, camera=cameras[i], frame=frames[i]))
    plans = duplicates(plans, strict)
    for i, plan in enumerate(plans):
        if plan.verdict == MASK:
            refusal = _rig_refusal(base, plan)
            if refusal is not None:
                plans[i] = skip(plan, refusal, strict)
    return plans


@dataclass(frozen=True)
class MaskOptions:
    """How a mask upload is read (docs/service.md "Masks"): the subject's category, whether an
    image listed without annotations is an empty mask, how file names map to views."""

    category: str | None = None
    empty_means_no_subject: bool = False
    name_pattern: str | None = None
    # The camera of an export whose images are named by frame alone (a CVAT video task of one
    # camera: frame_000012.PNG), as the CLI takes it from the camera folder the export is in.
    export_camera: str | None = None
    # A rig of several classes: category -> class (or void) for names that are not a class
    # (crossview/masks/class_ids.py); the form field's items parsed.
    class_map: dict[str, str] | None = None


def stage_mask_pixels(services: Services, pixels: np.ndarray, staged: list[StagedBlob]) -> tuple[str, int]:
    """One bool (H, W) map staged as the store's 0/255 PNG: (its sha256, its nonzero pixels)."""
    blob = services.blobs.stage_bytes(encode_mask_png(pixels), "image/png")
    staged.append(blob)
    return blob.sha256, int(np.count_nonzero(pixels))


def stage_view_mask(services: Services, camera: str, frame: int, source: str, view: ViewMask,
                    staged: list[StagedBlob]) -> MaskEntry:
    """The manifest entry of one decoded view: its subject staged as a 0/255 PNG and, when it has
    ignored pixels, its ignore mask staged beside it (never inside it: docs/service.md "Ignored
    pixels"). Every mask reader's output reaches the store through here; the caller commits
    ``staged`` with the manifest (all or nothing) and has matched the view's size to its image.
    A view of a rig of several classes is staged as its class map (8-bit gray PNG of class ids)."""
    if view.labels is not None:
        blob = services.blobs.stage_bytes(encode_png(view.labels), "image/png")
        staged.append(blob)
        sha256, pixels = blob.sha256, int(np.count_nonzero(view.labels))
    else:
        sha256, pixels = stage_mask_pixels(services, view.subject, staged)
    ignore_sha256 = ignore_pixels = None
    if view.ignore is not None and view.ignore.any():
        ignore_sha256, ignore_pixels = stage_mask_pixels(services, view.ignore, staged)
    return MaskEntry(camera, frame, sha256, pixels, source, ignore_sha256, ignore_pixels)


MASK_KINDS = ("mask", "ignore")


def check_mask_kinds(kinds: Sequence[str], count: int) -> list[str]:
    """Each file's ``kind`` field: none (every file a mask) or one per file, ``mask`` or ``ignore``."""
    if not kinds:
        return ["mask"] * count
    if len(kinds) != count:
        raise Invalid(f"kind: give one kind per file or none ({count} file(s), {len(kinds)} kind(s))")
    for k, kind in enumerate(kinds):
        if kind not in MASK_KINDS:
            raise Invalid(f"kind[{k}]: expected one of {', '.join(MASK_KINDS)}, got {str(kind)[:40]!r}")
    return list(kinds)


@retrying_races
def add_masks(services: Services, rig, uploads: Sequence[Upload], cameras: Sequence[str],
              frames: Sequence[int], kinds: Sequence[str] = (), options: MaskOptions = MaskOptions(),
              dry_run: bool = False) -> Manifest | list[Planned]:
    """PNG masks (one camera and frame per file, or mapped by ``name_pattern``), exports (COCO:
    mapped by file_name), and PNG ignore masks (``kind`` ``ignore``: nonzero = ignored,
    docs/service.md "Ignored pixels").

    Every mask is matched to its camera, image and size (from its PNG header or its export's
    image) before any is decoded; then they are decoded one at a time, each staged as a PNG and
    dropped, so a request holds one decoded mask whatever it claims (docs/security/memory.md).
    A dry run answers the plan of every record (its view, or why it is skipped) and stores nothing.

    A mask replaces the view's mask with its ignore mask (the one of this request, the void of
    its own file, or none); an ignore mask without its mask in the request replaces the ignore
    mask of the view's stored mask (one that ignores nothing removes it), and needs that mask.
    """
    if not uploads:
        raise Invalid("files: no mask uploaded")
    check_views(cameras, frames)
    kinds = check_mask_kinds(kinds, len(uploads))
    base = services.rigs.manifest(rig)
    try:
        mask_uploads, mask_cameras, mask_frames, ignores = _split_ignores(uploads, cameras, frames, kinds,
                                                                          services.settings.max_image_pixels)
        plans = plan_masks(services, base, mask_uploads, mask_cameras, mask_frames, options, strict=not dry_run)
        if dry_run:  # a rig of classes: each mask decoded, one at a time, for its classes' pixels
            return described(plans, base.classes)
        seen = {(plan.camera, plan.frame) for plan in plans if plan.verdict == MASK}
        limit = services.settings.max_image_pixels
        ignored = set()
        for what, camera, frame, header, _ in ignores:
            if (camera, frame) in ignored:
                raise Invalid(f"{what}: an ignore mask of camera {camera!r} frame {frame} is given twice")
            ignored.add((camera, frame))
            refusal = _rig_refusal(base, Planned(what, MASK, camera=camera, frame=frame, height=header.height,
                                                 width=header.width, source="png"))
            if refusal is not None:
                raise Invalid(f"{what}: {refusal}")
            if (camera, frame) not in seen and base.mask(camera, frame) is None:
                raise Invalid(f"{what}: an ignore mask needs its view's mask: the rig has no mask of camera "
                              f"{camera!r} at frame {frame} and this request gives none")
        staged: list[StagedBlob] = []
        try:
            ignore_of: dict[tuple[str, int], tuple[str | None, int | None]] = {}
            for what, camera, frame, _, upload in ignores:
                pixels = decode_mask(read_whole(upload.file), limit, what)
                # One that ignores nothing: every pixel counts, no blob.
                ignore_of[(camera, frame)] = stage_mask_pixels(services, pixels, staged) if pixels.any() \
                    else (None, None)
                del pixels
            entries = []
            for plan in plans:
                if plan.verdict != MASK:
                    continue
                view = plan.decode()
                if view.subject.shape != (plan.height, plan.width):  # a decoder that disagrees with the header
                    raise Invalid(f"{plan.file}: unreadable mask (decoded {view.subject.shape[1]}x"
                                  f"{view.subject.shape[0]}, its header says {plan.width}x{plan.height})")
                key = (plan.camera, plan.frame)
                if key in ignore_of:  # this request's ignore mask of the view is the one it keeps
                    entry = stage_view_mask(services, plan.camera, plan.frame, plan.source,
                                            ViewMask(view.subject, labels=view.labels), staged)
                    entry = dataclasses.replace(entry, ignore_sha256=ignore_of[key][0], ignore_pixels=ignore_of[key][1])
                else:  # the void of its own file (a palette PNG's 255, a void category), or none
                    entry = stage_view_mask(services, plan.camera, plan.frame, plan.source, view, staged)
                entries.append(entry)
                del view
            for key in sorted(set(ignore_of) - seen):  # ignore masks of stored masks
                sha256, count = ignore_of[key]
                entries.append(dataclasses.replace(base.mask(*key), ignore_sha256=sha256, ignore_pixels=count))
            if not entries:
                raise Invalid("files: no mask to store (every image is unlabeled; empty_means_no_subject=true "
                              "stores them as empty masks)")
            masks = sum(plan.verdict == MASK for plan in plans)
            description = f"masks: {masks} mask(s)" + (f", {len(ignores)} ignore mask(s)" if ignores else "")
            change = ManifestChange(description, set_masks=entries)
            return services.rigs.commit(rig, base.version, change, staged)
        finally:
            _discard(staged)
    except MaskFormatError as exc:
        raise Invalid(str(exc)) from None


def _split_ignores(uploads: Sequence[Upload], cameras: Sequence[str], frames: Sequence[int],
                   kinds: Sequence[str], limit: int) -> tuple[list[Upload], list[str], list[int], list[tuple]]:
    """The request's masks (uploads with the cameras and frames of their PNGs, in order) apart from
    its ignore PNGs ((what, camera, frame, header, upload) each). ``camera``/``frame`` are given
    per PNG, ignore PNGs included, in file order."""
    if "ignore" not in kinds:
        return list(uploads), list(cameras), list(frames), []
    masks, mask_cameras, mask_frames, ignores, png = [], [], [], [], 0
    for k, (upload, kind) in enumerate(zip(uploads, kinds)):
        what = f"files[{k}] ({check_file_name(upload.filename, f'files[{k}]') or 'unnamed'})"
        head = upload.file.read(HEAD_BYTES)
        upload.file.seek(0)
        export = is_export(head)
        if not export and png >= min(len(cameras), len(frames)):
            raise Invalid(f"camera, frame: give one camera and one frame per PNG (ignore masks included) when a "
                          f"kind is 'ignore' ({what} has none)")
        if kind == "ignore":
            if export:
                raise Invalid(f"kind[{k}]: {what} is a labeling tool's export; an ignore mask is a PNG of one "
                              f"camera and frame")
            ignores.append((what, cameras[png], frames[png], mask_header(head, limit, what), upload))
        else:
            masks.append(upload)
            if not export:
                mask_cameras.append(cameras[png])
                mask_frames.append(frames[png])
        png += 0 if export else 1
    return masks, mask_cameras, mask_frames, ignores


@retrying_races
def delete_mask(services: Services, rig, camera: str, frame: int) -> Manifest:
    base = services.rigs.manifest(rig)
    if base.mask(camera, frame) is None:
        raise NotFound(f"camera, frame: the rig has no mask of camera {camera!r} at frame {frame}")
    return services.rigs.commit(rig, base.version, ManifestChange(f"masks: deleted {camera} frame {frame}",
                                                                  drop_masks=[(camera, frame)]))


@retrying_races
def set_roi(services: Services, rig, roi: ROI | None) -> Manifest:
    base = services.rigs.manifest(rig)
    return services.rigs.commit(rig, base.version, ManifestChange("roi", roi=roi))

