"""Make a rig folder from a calibration file and image folders: the library side of ``crossview import``.

:func:`import_rig` does the whole import and :func:`parse_roi` reads ``--roi``. What an import
reads (the calibration formats, the image and mask layouts, JPEG masks), the undistortion, the
ROI it picks and the staged output are said once, in the command's help: the docstring of
crossview/commands/import_rig.py.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from crossview.errors import CrossviewError, RigFormatError
from crossview.formats.readers import read_calibration
from crossview.formats.rig_folder import (IMAGE_SUFFIXES, mask_from_gray, staged_folder, view_path,
                                          write_image, write_mask, write_rig_json)
from crossview.geometry import ROI, Rig
from crossview.names import parse_frame_name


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


def _mask_files(masks: Path, camera: str, photo: Path | None) -> dict[int, Path]:
    """``masks/<camera>/<frame>.*``; beside a photo, ``masks/<camera>.*`` or COLMAP's
    ``masks/<image file name>.png`` as frame 0."""
    if photo is None:
        return _frames_of(masks / camera)
    mask = _single_file(masks, camera, extra=(f"{photo.suffix}.png",))
    return {0: mask} if mask is not None else {}


def parse_roi(text: str) -> ROI:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise CrossviewError(f"--roi: expected six numbers x0,y0,z0,x1,y1,z1, got {text!r}") from None
    if len(values) != 6:
        raise CrossviewError(f"--roi: expected six numbers x0,y0,z0,x1,y1,z1, got {len(values)}")
    return ROI(values[:3], values[3:])


def import_rig(calibration: str | Path, images: str | Path, out: str | Path, *, masks: str | Path | None = None,
               format: str = "auto", roi: ROI | None = None, progress=None) -> Path:
    """Write the rig folder ``out``; returns it. Raises CrossviewError naming what is wrong."""
    import cv2

    rig = read_calibration(calibration, format=format)
    images, out = Path(images), Path(out)
    if out.exists() and any(out.iterdir()):
        raise CrossviewError(f"--out: {out} exists and is not empty")
    found = {cam.name: _image_files(images, cam.name) for cam in rig.cameras}
    image_files = {name: frames for name, (frames, _) in found.items()}
    photos = {name: frames[0] if is_photo else None for name, (frames, is_photo) in found.items()}
    missing = [name for name, frames in image_files.items() if not frames]
    if len(missing) == len(rig):
        raise RigFormatError(f"--images: no <camera>/<frame>.png|jpg nor <camera>.png|jpg under {images} for "
                             f"any camera of the calibration ({', '.join(rig.names[:5])}"
                             f"{', ...' if len(rig) > 5 else ''})")
    mask_files = {cam.name: _mask_files(Path(masks), cam.name, photos[cam.name]) for cam in rig.cameras} if masks else {}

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
            for frame, path in mask_files.get(cam.name, {}).items():
                m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
                if m is None:
                    raise RigFormatError(f"{path}: unreadable mask")
                if m.shape != (cam.height, cam.width):
                    raise CrossviewError(f"{path}: mask is {m.shape[1]}x{m.shape[0]}, camera {cam.name!r} "
                                         f"is calibrated at {cam.width}x{cam.height}")
                mask = cam.undistort_mask(mask_from_gray(m, path).astype(np.uint8))[0] > 0
                write_mask(view_path(tmp, "masks", cam.name, frame, ".png"), mask)
                hull_views.setdefault(frame, []).append((undistorted, mask))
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
        write_rig_json(Rig(rig.name, tuple(pinhole), roi), tmp)
    return out
