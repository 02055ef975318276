"""The rig folder (docs/architecture.md "Data on disk"): rig.json, images/<camera>/<frame>, masks/<camera>/<frame>.

A view's ignored pixels (pixels no loss or metric counts: a palette PNG's void border, a "void"
category) live beside its mask, never inside it: ``masks/<camera>/<frame>.ignore.png``, 0 / 255
(255 = ignored). A stored mask stays 0 / 255 subject, so an old folder and an old reader stay
valid; the frame listing never takes ``000012.ignore.png`` for a frame (its stem is no frame name).

Written by ``crossview synth``, read by ``crossview import``, the offline trainer and the tests.
Camera and rig names are names and frames are frame indices (crossview.names): rig.json is
refused otherwise, and files are written only through :func:`view_path`, under the folder.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from crossview.errors import CalibrationError, RigFormatError
from crossview.geometry.camera import Camera
from crossview.geometry.rig import ROI, Rig
# frame_name and FRAME_DIGITS are the rule's (crossview.names), importable from here as before.
from crossview.names import FRAME_DIGITS, check_name, frame_name, parse_frame_name, path_under  # noqa: F401

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
# A view's ignore mask: beside its mask, lossless only (a JPEG's noise would ignore pixels at random).
IGNORE_SUFFIX = ".ignore.png"


def view_path(root: str | Path, kind: str, camera: str, frame: int, suffix: str) -> Path:
    """``root/<kind>/<camera>/<frame><suffix>`` (kind ``images`` or ``masks``), refused
    (:class:`crossview.names.InvalidName`) unless the camera is a name, the frame a frame index and
    the path stays under ``root``."""
    return path_under(root, kind, check_name(camera, "camera"), frame_name(frame) + suffix)


def rig_from_dict(data: dict, source: str | None = None) -> Rig:
    if not isinstance(data, dict):
        raise RigFormatError(f"{source or 'rig'}: expected a JSON object")
    cams = data.get("cameras")
    if not isinstance(cams, list):
        raise CalibrationError(None, "cameras", "missing or not a list", source)
    cameras = []
    for i, entry in enumerate(cams):
        try:
            cameras.append(Camera.from_dict(entry))
        except CalibrationError as exc:
            exc.source = source
            raise CalibrationError(exc.camera if exc.camera is not None else f"#{i}", exc.field,
                                   exc.problem, source) from None
    roi = None
    if data.get("roi") is not None:
        r = data["roi"]
        if not isinstance(r, dict) or "min" not in r or "max" not in r:
            raise CalibrationError(None, "roi", "expected {\"min\": [x,y,z], \"max\": [x,y,z]}", source)
        roi = ROI(r["min"], r["max"])
    from crossview.classes import check_classes

    classes = check_classes(data.get("classes"), source)
    try:
        return Rig(data.get("name", "rig"), tuple(cameras), roi, classes)
    except CalibrationError as exc:
        raise CalibrationError(exc.camera, exc.field, exc.problem, source) from None


def rig_to_dict(rig: Rig) -> dict:
    out = {"name": rig.name, "roi": rig.roi.to_dict() if rig.roi is not None else None,
           "cameras": [c.to_dict() for c in rig.cameras]}
    if rig.classes:  # a rig of one class writes the rig.json it wrote before classes existed
        out["classes"] = list(rig.classes)
    return out


def write_json_atomic(path: Path, data) -> None:
    """Write JSON so that a reader never sees a half-written file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(data, fh, indent=1)
    os.replace(tmp, path)


@contextmanager
def staged_folder(out: str | Path) -> Iterator[Path]:
    """Write a whole folder or nothing: yields a temporary sibling of ``out`` to fill; on success
    it replaces ``out`` (an existing ``out`` is removed first), on any error it is deleted."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.partial-"))
    try:
        yield tmp
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def read_rig_json(path: str | Path) -> Rig:
    path = Path(path)
    if path.is_dir():
        path = path / "rig.json"
    if not path.exists():
        raise RigFormatError(f"{path}: no rig.json")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise RigFormatError(f"{path}: not valid JSON ({exc})") from None
    return rig_from_dict(data, str(path))


def write_rig_json(rig: Rig, folder: str | Path) -> Path:
    path = Path(folder) / "rig.json"
    write_json_atomic(path, rig_to_dict(rig))
    return path


@dataclass(frozen=True)
class RigFolder:
    """A rig folder on disk: its rig and where each camera's frames and masks live."""

    root: Path
    rig: Rig

    @classmethod
    def open(cls, root: str | Path) -> "RigFolder":
        root = Path(root)
        return cls(root, read_rig_json(root / "rig.json"))

    def _files(self, kind: str, camera: str) -> dict[int, Path]:
        folder = self.root / kind / camera
        if not folder.is_dir():
            return {}
        out = {}
        for p in folder.iterdir():
            frame = parse_frame_name(p.stem)
            if p.suffix.lower() in IMAGE_SUFFIXES and frame is not None:
                out[frame] = p
        return dict(sorted(out.items()))

    def image_paths(self, camera: str) -> dict[int, Path]:
        return self._files("images", camera)

    def mask_paths(self, camera: str) -> dict[int, Path]:
        return self._files("masks", camera)

    def ignore_paths(self, camera: str) -> dict[int, Path]:
        """frame -> ``masks/<camera>/<frame>.ignore.png``, the views of ``camera`` with ignored pixels."""
        folder = self.root / "masks" / camera
        if not folder.is_dir():
            return {}
        out = {}
        for p in folder.iterdir():
            if p.name.lower().endswith(IGNORE_SUFFIX):
                frame = parse_frame_name(p.name[:-len(IGNORE_SUFFIX)])
                if frame is not None:
                    out[frame] = p
        return dict(sorted(out.items()))

    def frames(self) -> list[int]:
        """Frames that every camera has an image for."""
        sets = [set(self.image_paths(c.name)) for c in self.rig.cameras]
        return sorted(set.intersection(*sets)) if sets else []

    def read_image(self, camera: str, frame: int) -> np.ndarray:
        """RGB uint8 (H, W, 3)."""
        import cv2

        path = self.image_paths(camera).get(int(frame))
        if path is None:
            raise RigFormatError(f"{self.root}: no image for camera {camera!r} frame {frame}")
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise RigFormatError(f"{path}: unreadable image")
        return bgr[:, :, ::-1].copy()

    def read_mask(self, camera: str, frame: int) -> np.ndarray | None:
        """bool (H, W), or None when the camera has no mask for that frame."""
        import cv2

        path = self.mask_paths(camera).get(int(frame))
        if path is None:
            return None
        m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise RigFormatError(f"{path}: unreadable mask")
        return mask_from_gray(m, path)

    def read_class_map(self, camera: str, frame: int) -> np.ndarray | None:
        """uint8 (H, W) class ids (0 background, 1..K: ``rig.classes``), or None when the camera
        has no mask for that frame. A rig of one class: its subject mask as 0 / 1."""
        if not self.rig.classes:
            mask = self.read_mask(camera, frame)
            return None if mask is None else mask.astype(np.uint8)
        from crossview.classes import class_map_from_gray

        path = self.mask_paths(camera).get(int(frame))
        if path is None:
            return None
        if path.suffix.lower() in LOSSY_MASK_SUFFIXES:
            raise RigFormatError(f"{path}: a class map must be lossless (PNG): a JPEG's noise changes class ids")
        from PIL import Image

        try:
            with Image.open(path) as image:
                if image.mode not in ("L", "P"):  # a palette PNG's indices are its class ids
                    raise RigFormatError(f"{path}: a class map is a gray or palette PNG, got mode {image.mode}")
                m = np.asarray(image)
        except (OSError, ValueError, SyntaxError) as exc:
            raise RigFormatError(f"{path}: unreadable mask ({exc})") from None
        return class_map_from_gray(m, self.rig.classes, path)

    def read_ignore(self, camera: str, frame: int, shape: tuple[int, int] | None = None) -> np.ndarray | None:
        """bool (H, W), True where the view's pixels are ignored; None when it has no ignore file.

        ``shape``: the mask's (H, W), which an ignore mask must have (RigFormatError otherwise).
        """
        import cv2

        path = self.ignore_paths(camera).get(int(frame))
        if path is None:
            return None
        m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise RigFormatError(f"{path}: unreadable ignore mask")
        if shape is not None and m.shape != tuple(shape):
            raise RigFormatError(f"{path}: ignore mask is {m.shape[1]}x{m.shape[0]}, its mask is "
                                 f"{shape[1]}x{shape[0]}")
        return m > 0

    def read_view_mask(self, camera: str, frame: int):
        """The view's :class:`crossview.masks.types.ViewMask` (subject and ignored pixels), or
        None when the camera has no mask for that frame (an ignore file alone labels nothing)."""
        from crossview.masks.types import ViewMask

        subject = self.read_mask(camera, frame)
        if subject is None:
            return None
        return ViewMask(subject, self.read_ignore(camera, frame, subject.shape))


# A JPEG's compression rings around every edge and speckles flat areas with small nonzero
# values: read as "> 0" they became subject (about 3% extra pixels on hand-drawn masks, issue
# 11). A lossy mask is subject where it is brighter than mid-grey; a lossless one where nonzero.
LOSSY_MASK_SUFFIXES = (".jpg", ".jpeg")
LOSSY_MASK_THRESHOLD = 127


def mask_from_gray(gray: np.ndarray, path: str | Path) -> np.ndarray:
    """bool (H, W) subject mask from a grayscale mask image read from ``path``.

    PNG (lossless): nonzero is subject. JPEG: above ``LOSSY_MASK_THRESHOLD`` (127 of 255) is
    subject, so that compression noise is not (docs/calibration-formats.md).
    """
    if Path(path).suffix.lower() in LOSSY_MASK_SUFFIXES:
        return gray > LOSSY_MASK_THRESHOLD
    return gray > 0


def write_image(path: Path, rgb: np.ndarray) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[:, :, ::-1])):
        raise RigFormatError(f"{path}: could not write image")


def write_mask(path: Path, mask: np.ndarray) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), (np.asarray(mask) > 0).astype(np.uint8) * 255):
        raise RigFormatError(f"{path}: could not write mask")


def ignore_path(root: str | Path, camera: str, frame: int) -> Path:
    """``root/masks/<camera>/<frame>.ignore.png``, refused as :func:`view_path` refuses."""
    return view_path(root, "masks", camera, frame, IGNORE_SUFFIX)


def _write_png_atomic(path: Path, gray: np.ndarray, what: str) -> None:
    """A 0/255 PNG through a temporary name in its folder: a reader never sees half of it."""
    import cv2

    ok, data = cv2.imencode(".png", gray)
    if not ok:
        raise RigFormatError(f"{path}: could not encode {what}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data.tobytes())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_view_mask(root: str | Path, camera: str, frame: int, view) -> Path:
    """Write a :class:`crossview.masks.types.ViewMask` into the rig folder ``root``: its subject as
    ``masks/<camera>/<frame>.png`` (0/255) and, when it has ignored pixels, ``<frame>.ignore.png``
    (0/255, 255 = ignored) beside it; a stale ignore file of that view is removed otherwise. Each
    file whole or not at all (temporary name, then renamed). Returns the mask's path.

    This is the one function a mask reader's output goes through on its way into a rig folder
    (``crossview import``, the worker's cache writes the blobs as they are).
    """
    subject = np.asarray(view.subject)
    if subject.ndim != 2:
        raise ValueError(f"subject: expected an (H, W) mask, got shape {subject.shape}")
    mask_path = view_path(root, "masks", camera, frame, ".png")
    ignore_file = ignore_path(root, camera, frame)
    ignore = None if view.ignore is None else np.asarray(view.ignore, dtype=bool)
    if ignore is not None and ignore.shape != subject.shape:
        raise ValueError(f"ignore: mask {ignore.shape} is not the subject mask's {subject.shape}")
    _write_png_atomic(mask_path, (subject > 0).astype(np.uint8) * 255, "mask")
    if ignore is not None and ignore.any():
        _write_png_atomic(ignore_file, ignore.astype(np.uint8) * 255, "ignore mask")
    else:
        ignore_file.unlink(missing_ok=True)
    return mask_path


def write_class_map(root: str | Path, camera: str, frame: int, labels: np.ndarray, classes: tuple[str, ...]) -> Path:
    """Write a class map (uint8 (H, W), 0 background, 1..K) as ``masks/<camera>/<frame>.png``,
    whole or not at all; refused (ValueError) when a value is not a class id of ``classes``.
    The view's ignore file is left as it is (write_view_mask writes both for one class)."""
    labels = np.asarray(labels)
    if labels.ndim != 2 or labels.dtype != np.uint8:
        raise ValueError(f"labels: expected uint8 (H, W) class ids, got {labels.dtype} {labels.shape}")
    if int(labels.max(initial=0)) > len(classes):
        raise ValueError(f"labels: value {int(labels.max())} is not a class id (1..{len(classes)})")
    path = view_path(root, "masks", camera, frame, ".png")
    _write_png_atomic(path, labels, "class map")
    return path
