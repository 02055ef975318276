"""Make a rig folder from a calibration file and image folders: the library side of ``crossview import``.

:func:`import_rig` does the whole import, :func:`plan_masks` says what each file of the masks
folder becomes (the dry run's listing) and :func:`parse_roi` reads ``--roi``. What an import
reads (the calibration formats, the image and mask layouts, exports, JPEG and palette masks), the
undistortion, the ROI it picks and the staged output are said once, in the command's help: the
docstring of crossview/commands/import_rig.py.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crossview.errors import CrossviewError, MaskFormatError, RigFormatError
from crossview.formats.readers import read_calibration
from crossview.formats.rig_folder import (IMAGE_SUFFIXES, staged_folder, view_path, write_class_map, write_image,
                                          write_rig_json, write_view_mask)
from crossview.geometry import ROI, Rig
from crossview.masks.mapping import (MASK, SKIPPED, Planned, check_class_options, described, duplicates, plan_export,
                                     plan_named, skip)
from crossview.masks.naming import NamePattern
from crossview.masks.png import LABELMAP, Label, decode_mask, read_labelmap
from crossview.masks.readers import EXPORT_SUFFIXES, detect_format, read_export
from crossview.masks.types import ViewMask
from crossview.names import parse_frame_name

# What parsing one export may take on this machine (the server bounds it by
# CROSSVIEW_MAX_COCO_PARSE_BYTES; here the file is the user's own).
LOCAL_MAX_PARSE_BYTES = 8 << 30


def _frames_of(folder: Path) -> dict[int, Path]:
    if not folder.is_dir():
        return {}
    frames = ((parse_frame_name(p.stem), p) for p in sorted(folder.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES)
    return {frame: p for frame, p in frames if frame is not None}


def _single_file(folder: Path, name: str, extra: tuple[str, ...] = ()) -> Path | None:
    """``folder/<name><suffix>`` for an image suffix (any case), else ``folder/<name><extra>``."""
    if not folder.is_dir():  # a camera name is a name (crossview.names): never a path below folder
        return None
    wanted = {name + suffix for suffix in IMAGE_SUFFIXES} | {name + e for e in extra}
    matches = sorted(p for p in folder.iterdir() if p.is_file()
                     and (p.name in wanted or p.name.lower() in {w.lower() for w in wanted}))
    return matches[0] if matches else None


def _image_files(images: Path, camera: str) -> tuple[dict[int, Path], bool]:
    """A camera's frames, and whether they are one photo: ``images/<camera>/<frame>.*``, else
    its one photo ``images/<camera>.*`` as frame 0."""
    frames = _frames_of(images / camera)
    if frames:
        return frames, False
    photo = _single_file(images, camera)
    return ({0: photo}, True) if photo is not None else ({}, False)


@dataclass(frozen=True)
class MaskOptions:
    """How the masks folder is read: the subject's category (a COCO category name, a palette
    index or a label map name; default the only one), whether an image an export lists without
    annotations is an empty mask (default: unlabeled, no mask), and a file name pattern."""

    category: str | None = None
    empty_means_no_subject: bool = False
    name_pattern: str | None = None
    # A rig of several classes: export category or label map name -> the rig's class (or void),
    # for names that are not a class themselves (crossview/masks/class_ids.py).
    class_map: dict[str, str] | None = None


def _photo_mask(masks: Path, camera: str, photo: Path) -> Path | None:
    """Beside a photo, ``masks/<camera>.*`` or COLMAP's ``masks/<image file name>.png``."""
    return _single_file(masks, camera, extra=(f"{photo.suffix}.png",))


def _read_view(path: Path, category: str | None, labels: list[Label] | None, classes: tuple[str, ...] = (),
               class_map: dict[str, str] | None = None) -> ViewMask:
    return decode_mask(path.read_bytes(), str(path), category=category, labels=labels, classes=classes,
                       class_map=class_map)


def _mask_folder_files(masks: Path) -> list[Path]:
    """Every file under the masks folder, sorted, hidden files and folders left out."""
    return sorted(p for p in masks.rglob("*") if p.is_file()
                  and not any(part.startswith(".") for part in p.relative_to(masks).parts))


def plan_masks(masks: str | Path, rig: Rig, photos: dict[str, Path | None], options: MaskOptions = MaskOptions(),
               strict: bool = True) -> list[Planned]:
    """What each file of the masks folder becomes, before anything is decoded: a camera's mask
    at a frame, an export's images (each a mask, or unlabeled), or skipped with the reason.
    ``strict`` (a real import): a mask file or labeled image that maps to no camera of the
    calibration is refused, naming it; otherwise it is listed as skipped (the dry run)."""
    masks = Path(masks)
    try:
        check_class_options(rig.classes, options.category, options.class_map or {}, "--class-map")
    except MaskFormatError as exc:
        raise CrossviewError(str(exc).replace("category: ", "--category: ", 1)) from None
    # One export file (a labeling tool's annotations.xml, a COCO or Label Studio JSON) is read as
    # the folder that holds only it.
    single = masks.is_file() and masks.suffix.lower() in EXPORT_SUFFIXES
    if not single and not masks.is_dir():
        raise CrossviewError(f"--masks: {masks} is neither a folder nor an export file "
                             f"({', '.join(EXPORT_SUFFIXES)})")
    files = [masks] if single else None
    masks = masks.parent if single else masks
    pattern = NamePattern.compile(options.name_pattern) if options.name_pattern else None
    labelmap = None if single else next((p for p in masks.iterdir() if p.is_file() and p.name.lower() == LABELMAP),
                                        None)
    labels = read_labelmap(labelmap.read_text(errors="replace"), str(labelmap)) if labelmap else None
    max_pixels = max(cam.width * cam.height for cam in rig.cameras)
    # Photo collections (one image per camera) name their masks after the camera or the photo.
    taken = {}
    for name, photo in photos.items():
        path = _photo_mask(masks, name, photo) if photo is not None and not single else None
        if path is not None:
            taken[path] = name
    decode = functools.partial(_read_view, category=options.category, labels=labels, classes=rig.classes,
                               class_map=options.class_map)
    plans: list[Planned] = []
    for path in files if files is not None else _mask_folder_files(masks):
        rel = path.relative_to(masks).as_posix()
        suffix = path.suffix.lower()
        if path == labelmap:
            continue
        if path in taken:
            plans.append(Planned(rel, MASK, taken[path], 0, source="png", decode=functools.partial(decode, path)))
        elif suffix in EXPORT_SUFFIXES:
            data = path.read_bytes()
            images = read_export(data, rel, max_pixels=max_pixels, max_parse_bytes=LOCAL_MAX_PARSE_BYTES)
            folder = Path(rel).parent.as_posix()
            plans += plan_export(images, rel, detect_format(data) or "coco", category=options.category,
                                 empty_means_no_subject=options.empty_means_no_subject, pattern=pattern,
                                 prefix="" if folder == "." else folder, strict=strict, classes=rig.classes,
                                 class_map=options.class_map)
        elif suffix in IMAGE_SUFFIXES:
            plan = Planned(rel, MASK, source=suffix.lstrip("."), decode=functools.partial(decode, path))
            plans.append(plan_named(plan, rel, pattern, strict, field="file"))
        else:
            plans.append(Planned(rel, SKIPPED, reason=f"not a mask image ({', '.join(IMAGE_SUFFIXES)}) nor an "
                                                      f"export ({', '.join(EXPORT_SUFFIXES)})"))
    known = {cam.name: cam for cam in rig.cameras}
    for i, plan in enumerate(plans):
        if plan.verdict != MASK:
            continue
        cam = known.get(plan.camera)
        if cam is None:
            plans[i] = skip(plan, f"camera {plan.camera!r} is not in the calibration (cameras: "
                                  f"{', '.join(rig.names[:8])}{', ...' if len(rig) > 8 else ''})", strict)
        elif plan.height is not None and (plan.height, plan.width) != (cam.height, cam.width):
            plans[i] = skip(plan, f"mask is {plan.width}x{plan.height}, camera {cam.name!r} is calibrated at "
                                  f"{cam.width}x{cam.height}", strict)
    return duplicates(plans, strict)


def parse_roi(text: str) -> ROI:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise CrossviewError(f"--roi: expected six numbers x0,y0,z0,x1,y1,z1, got {text!r}") from None
    if len(values) != 6:
        raise CrossviewError(f"--roi: expected six numbers x0,y0,z0,x1,y1,z1, got {len(values)}")
    return ROI(values[:3], values[3:])


def _check_images(rig: Rig, images: Path, out: Path | None) -> tuple[dict[str, dict[int, Path]], dict]:
    if out is not None and out.exists() and any(out.iterdir()):
        raise CrossviewError(f"--out: {out} exists and is not empty")
    found = {cam.name: _image_files(images, cam.name) for cam in rig.cameras}
    image_files = {name: frames for name, (frames, _) in found.items()}
    photos = {name: frames[0] if is_photo else None for name, (frames, is_photo) in found.items()}
    missing = [name for name, frames in image_files.items() if not frames]
    if len(missing) == len(rig):
        raise RigFormatError(f"--images: no <camera>/<frame>.png|jpg nor <camera>.png|jpg under {images} for "
                             f"any camera of the calibration ({', '.join(rig.names[:5])}"
                             f"{', ...' if len(rig) > 5 else ''})")
    return image_files, photos


def _calibrated_rig(calibration: str | Path, format: str, classes: tuple[str, ...] | None) -> Rig:
    """The calibration's rig with its subject classes: ``classes`` (``--classes``) when given,
    else the calibration's own (a rig.json's ``classes``); refused when both are given and differ."""
    rig = read_calibration(calibration, format=format)
    if classes is None:
        return rig
    from crossview.classes import check_classes

    classes = check_classes(list(classes), "--classes")
    if rig.classes and rig.classes != classes:
        raise CrossviewError(f"--classes: {', '.join(classes)}: the calibration names its classes "
                             f"({', '.join(rig.classes)}); leave --classes out or give the same")
    return Rig(rig.name, rig.cameras, rig.roi, classes)


def dry_run(calibration: str | Path, images: str | Path, masks: str | Path, *, format: str = "auto",
            options: MaskOptions = MaskOptions(), classes: tuple[str, ...] | None = None) -> list[Planned]:
    """What an import would make of each file of the masks folder; nothing is written. A rig of
    several classes: each mask is decoded to say its classes' pixels and overlaps."""
    rig = _calibrated_rig(calibration, format, classes)
    _, photos = _check_images(rig, Path(images), None)
    return described(plan_masks(masks, rig, photos, options, strict=False), rig.classes)


def import_rig(calibration: str | Path, images: str | Path, out: str | Path, *, masks: str | Path | None = None,
               format: str = "auto", roi: ROI | None = None, progress=None,
               options: MaskOptions = MaskOptions(), classes: tuple[str, ...] | None = None) -> Path:
    """Write the rig folder ``out``; returns it. Raises CrossviewError naming what is wrong.
    ``classes``: the rig's subject classes (default the calibration's; none: one class)."""
    import cv2

    rig = _calibrated_rig(calibration, format, classes)
    images, out = Path(images), Path(out)
    image_files, photos = _check_images(rig, images, out)
    mask_plans: dict[str, list[Planned]] = {}
    if masks:
        for plan in plan_masks(masks, rig, photos, options, strict=True):
            if plan.verdict == MASK:
                mask_plans.setdefault(plan.camera, []).append(plan)

    with staged_folder(out) as tmp:
        pinhole, hull_views = [], {}
        for i, cam in enumerate(rig.cameras):
            undistorted = cam.replace(dist=np.zeros(0))
            pinhole.append(undistorted)
            for frame, path in image_files[cam.name].items():
                bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
                if bgr is None:
                    raise RigFormatError(f"{path}: unreadable image")
                if bgr.shape[:2] != (cam.height, cam.width):
                    raise CrossviewError(f"{path}: image is {bgr.shape[1]}x{bgr.shape[0]}, camera {cam.name!r} "
                                         f"is calibrated at {cam.width}x{cam.height}")
                rgb, _ = cam.undistort_image(bgr[:, :, ::-1].copy())
                write_image(view_path(tmp, "images", cam.name, frame, ".png"), rgb)
            for plan in mask_plans.get(cam.name, []):
                view = plan.decode()
                if view.subject.shape != (cam.height, cam.width):
                    raise CrossviewError(f"{Path(masks) / plan.file}: mask is {view.subject.shape[1]}x"
                                         f"{view.subject.shape[0]}, camera {cam.name!r} is calibrated at "
                                         f"{cam.width}x{cam.height}")
                ignore = None if view.ignore is None else cam.undistort_mask(view.ignore.astype(np.uint8))[0] > 0
                if rig.classes:  # a class map: undistorted by nearest neighbour, so ids stay ids
                    labels = cam.undistort_mask(view.labels)[0]
                    mask = labels > 0
                    # Its ignore file as for one class, then the mask itself as the class map.
                    write_view_mask(tmp, cam.name, plan.frame, ViewMask(mask, ignore))
                    write_class_map(tmp, cam.name, plan.frame, labels, rig.classes)
                else:
                    mask = cam.undistort_mask(view.subject.astype(np.uint8))[0] > 0
                    # The subject as masks/<camera>/<frame>.png, its void (a palette PNG's 255, a
                    # void category) as <frame>.ignore.png beside it (docs/training.md "Ignored pixels").
                    write_view_mask(tmp, cam.name, plan.frame, ViewMask(mask, ignore))
                # An ignored pixel may be subject: the ROI's hull keeps it (as load_rig_data's does).
                hull_views.setdefault(plan.frame, []).append((undistorted, mask if ignore is None else mask | ignore))
            if progress is not None:
                progress(i + 1, len(rig))
        if roi is None:
            frames = [f for f, views in sorted(hull_views.items()) if len(views) >= 2]
            if not frames:
                raise CrossviewError("--roi: not given, and no frame has masks in two cameras to estimate it from")
            from crossview.geometry.roi import estimate_roi

            views = hull_views[frames[0]]
            # A voxel must be seen by most of the masked views: with only "two views" a phantom
            # cone near the cameras survives on rings (docs/geometry.md, Middlebury).
            roi = estimate_roi([c for c, _ in views], [m for _, m in views],
                               min_views=max(2, (len(views) + 1) // 2))
        write_rig_json(Rig(rig.name, tuple(pinhole), roi, rig.classes), tmp)
    return out
