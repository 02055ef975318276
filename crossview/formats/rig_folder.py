"""The rig folder (docs/architecture.md "Data on disk"): rig.json, images/<camera>/<frame>, masks/<camera>/<frame>.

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
    try:
        return Rig(data.get("name", "rig"), tuple(cameras), roi)
    except CalibrationError as exc:
        raise CalibrationError(exc.camera, exc.field, exc.problem, source) from None


def rig_to_dict(rig: Rig) -> dict:
    return {"name": rig.name, "roi": rig.roi.to_dict() if rig.roi is not None else None,
            "cameras": [c.to_dict() for c in rig.cameras]}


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
