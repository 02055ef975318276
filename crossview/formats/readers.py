"""One entry point for every calibration format: :func:`read_calibration` and :func:`detect_format`.

Formats (docs/calibration-formats.md has the fields and errors of each):

============  ==================================================  =============================
format        recognised by                                       reader
============  ==================================================  =============================
rig           ``rig.json``, or a folder holding one               rig_folder.read_rig_json
colmap        ``cameras.txt``/``images.txt``, or a folder with     colmap.read_colmap_text
              both (also ``sparse/0`` below the folder)
nerfstudio    ``transforms*.json``, a folder with                 nerfstudio.read_nerfstudio
              ``transforms.json``, or JSON with a ``frames`` list
panoptic      ``calibration_*.json``, or JSON whose cameras carry  panoptic.read_panoptic
              ``resolution``/``distCoef``
middlebury    ``*_par.txt``, or text whose first line is a count   middlebury.read_middlebury_par
opencv        ``.yaml``, ``.yml``, ``.xml``                        opencv.read_opencv
projection    other ``.txt`` holding 12 numbers (a 3x4 P)          projection.read_projection_txt
============  ==================================================  =============================

Every reader returns a :class:`Rig`; the projection reader's single camera is wrapped in one.
"""
from __future__ import annotations

import json
from pathlib import Path

from crossview.errors import RigFormatError
from crossview.formats import FORMATS
from crossview.formats.projection import build_rig
from crossview.geometry.rig import Rig


def _json_format(path: Path) -> str | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(data, dict):
        return None
    if isinstance(data.get("frames"), list):
        return "nerfstudio"
    cameras = data.get("cameras")
    if isinstance(cameras, list) and cameras and isinstance(cameras[0], dict):
        if "resolution" in cameras[0] or "distCoef" in cameras[0]:
            return "panoptic"
        if "width" in cameras[0]:
            return "rig"
    return None


def _text_format(path: Path) -> str | None:
    try:
        lines = [line.split("#", 1)[0].strip() for line in path.read_text().splitlines()]
    except (OSError, UnicodeDecodeError):
        return None
    lines = [line for line in lines if line]
    if not lines:
        return None
    if lines[0].isdigit() and len(lines) > 1 and len(lines[1].split()) == 22:
        return "middlebury"
    tokens = [tok for line in lines if line.upper() != "CONTOUR" for tok in line.split()]
    try:
        [float(tok) for tok in tokens]
    except ValueError:
        return None
    return "projection" if len(tokens) == 12 else None


def detect_format(path: str | Path) -> str:
    """The format of ``path`` (one of :data:`FORMATS`), from its name and, if need be, content."""
    path = Path(path)
    if path.is_dir():
        if (path / "rig.json").is_file():
            return "rig"
        if (path / "cameras.txt").is_file() and (path / "images.txt").is_file():
            return "colmap"
        if (path / "sparse" / "0" / "cameras.txt").is_file():
            return "colmap"
        if (path / "transforms.json").is_file():
            return "nerfstudio"
        raise RigFormatError(f"{path}: no calibration found in this folder (rig.json, cameras.txt + "
                             "images.txt, transforms.json)")
    if not path.is_file():
        raise RigFormatError(f"{path}: no such calibration file")
    name, suffix = path.name.lower(), path.suffix.lower()
    if name == "rig.json":
        return "rig"
    if name in ("cameras.txt", "images.txt"):
        return "colmap"
    if name.startswith("transforms") and suffix == ".json":
        return "nerfstudio"
    if name.startswith("calibration_") and suffix == ".json":
        return "panoptic"
    if name.endswith("_par.txt"):
        return "middlebury"
    if suffix in (".yaml", ".yml", ".xml"):
        return "opencv"
    found = _json_format(path) if suffix == ".json" else _text_format(path) if suffix == ".txt" else None
    if found is None:
        raise RigFormatError(f"{path}: unknown calibration format (formats: {', '.join(FORMATS)})")
    return found


def read_calibration(path: str | Path, format: str = "auto", **options) -> Rig:
    """Read any supported calibration into a Rig.

    ``format``: ``"auto"`` (:func:`detect_format`) or one of :data:`FORMATS`. ``options`` go to
    the reader: ``width``/``height`` (projection, required; middlebury, when no image is next to
    the file), ``types`` (panoptic), ``original_world`` (nerfstudio), ``name`` (projection).
    """
    path = Path(path)
    if format == "auto":
        format = detect_format(path)
    if format == "rig":
        from crossview.formats.rig_folder import read_rig_json
        return read_rig_json(path, **options)
    if format == "colmap":
        from crossview.formats.colmap import read_colmap_text
        if path.is_dir() and not (path / "cameras.txt").is_file() and (path / "sparse" / "0").is_dir():
            path = path / "sparse" / "0"
        return read_colmap_text(path, **options)
    if format == "nerfstudio":
        from crossview.formats.nerfstudio import read_nerfstudio
        return read_nerfstudio(path, **options)
    if format == "panoptic":
        from crossview.formats.panoptic import read_panoptic
        return read_panoptic(path, **options)
    if format == "middlebury":
        from crossview.formats.middlebury import read_middlebury_par
        return read_middlebury_par(path, **options)
    if format == "opencv":
        from crossview.formats.opencv import read_opencv
        return read_opencv(path, **options)
    if format == "projection":
        from crossview.formats.projection import read_projection_txt
        if "width" not in options or "height" not in options:
            raise RigFormatError(f"{path}: a projection matrix has no image size; pass width and height")
        return build_rig(path.stem, [read_projection_txt(path, **options)], str(path))
    raise RigFormatError(f"unknown calibration format {format!r} (formats: {', '.join(FORMATS)})")
