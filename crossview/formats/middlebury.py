"""Middlebury multi-view stereo ``*_par.txt`` calibration files.

Format (Seitz et al., Middlebury multi-view evaluation): the first line is the number of
images; then one line per image, ``imgname k11 k12 k13 k21 ... k33 r11 ... r33 t1 t2 t3``, with
projection ``K [R | t]`` world-to-camera, pixel origin top-left (taken as the docs/architecture.md
convention, no offset). Camera names are the image file stems (``dinoSR0001``).

The files hold no image size: it is read from the image next to the par file (the PNG header
only, nothing is decoded) or, when the image is absent, taken from ``width``/``height``.
The rotations are printed to about 1e-6, so they are snapped to the nearest rotation (see
:mod:`crossview.formats.projection`).
"""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from crossview.errors import CalibrationError, RigFormatError
from crossview.formats.projection import build_camera, build_rig, read_text
from crossview.geometry.camera import Camera
from crossview.geometry.rig import Rig

VALUES_PER_LINE = 21  # 9 for K, 9 for R, 3 for t


def image_size(path: Path) -> tuple[int, int] | None:
    """(width, height) of the image at ``path``, or None when there is no such file.

    PNG sizes come from the IHDR header (24 bytes read); other formats are decoded by OpenCV.
    """
    if not path.is_file():
        return None
    with open(path, "rb") as fh:
        head = fh.read(24)
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        width, height = struct.unpack(">II", head[16:24])
        return int(width), int(height)
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise RigFormatError(f"{path}: unreadable image")
    return int(image.shape[1]), int(image.shape[0])


def read_middlebury_par(path: str | Path, width: int | None = None, height: int | None = None) -> Rig:
    """Read a ``*_par.txt`` file into a Rig named after the file (``dinoSR``).

    Raises RigFormatError when the count line or a value is not a number, CalibrationError
    (field ``"count"``) when the count disagrees with the lines, (field ``"values"``) for a line
    without 21 numbers, (``"width"``/``"height"``) when no size is known or the image disagrees
    with the given one, and whatever Camera rejects (K, R, t) naming the camera and the file.
    """
    path = Path(path)
    source = str(path)
    lines = [line.strip() for line in read_text(path).splitlines()]
    lines = [line for line in lines if line]
    if not lines:
        raise RigFormatError(f"{path}: empty par file")
    try:
        count = int(lines[0])
    except ValueError:
        raise RigFormatError(f"{path}: first line must be the number of images, got {lines[0]!r}") from None
    entries = lines[1:]
    if count != len(entries):
        raise CalibrationError(None, "count", f"first line says {count} images, file has {len(entries)}", source)
    cameras: list[Camera] = []
    for line in entries:
        image_name, *tokens = line.split()
        name = Path(image_name).stem
        try:
            values = np.array([float(v) for v in tokens])
        except ValueError as exc:
            raise RigFormatError(f"{path}: camera {name!r}: not a number ({exc})") from None
        if values.size != VALUES_PER_LINE:
            raise CalibrationError(name, "values", f"expected {VALUES_PER_LINE} numbers "
                                   f"(K 3x3, R 3x3, t 3), got {values.size}", source)
        size = _camera_size(path.parent / image_name, name, width, height, source)
        cameras.append(build_camera(name, K=values[:9].reshape(3, 3), R=values[9:18].reshape(3, 3),
                                    t=values[18:], width=size[0], height=size[1], source=source))
    rig_name = path.stem[: -len("_par")] if path.stem.endswith("_par") else path.stem
    return build_rig(rig_name, cameras, source)


def _camera_size(image: Path, name: str, width, height, source: str) -> tuple[int, int]:
    found = image_size(image)
    if found is None:
        if width is None or height is None:
            raise CalibrationError(name, "width", f"no image {image.name} next to the par file; "
                                   "pass width and height", source)
        return width, height
    for axis, given, actual in (("width", width, found[0]), ("height", height, found[1])):
        if given is not None and given != actual:
            raise CalibrationError(name, axis, f"given {given}, but {image.name} is "
                                   f"{found[0]}x{found[1]}", source)
    return found


def write_middlebury_par(rig: Rig | list[Camera], path: str | Path, image_suffix: str = ".png") -> Path:
    """Write cameras as a par file (image names ``<camera><image_suffix>``; 17 digits, exact).

    Distortion and image size are not representable: distorted cameras are refused.
    """
    path = Path(path)
    lines = [str(len(rig))]
    for cam in rig:
        if not cam.is_pinhole:
            raise CalibrationError(cam.name, "dist", "the par format has no distortion; undistort first")
        numbers = np.concatenate([cam.K.reshape(-1), cam.R.reshape(-1), cam.t])
        lines.append(f"{cam.name}{image_suffix} " + " ".join(f"{v:.17g}" for v in numbers))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path
