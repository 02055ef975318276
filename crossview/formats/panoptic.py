"""CMU Panoptic Studio calibration JSON (``calibration_<sequence>.json``).

``{"calibName": ..., "cameras": [{"name": "00_00", "type": "hd", "resolution": [w, h],
"K": 3x3, "distCoef": [k1, k2, p1, p2, k3], "R": 3x3, "t": [[x], [y], [z]]}, ...]}``

``R`` and ``t`` are world-to-camera (the Panoptic toolbox projects with OpenCV's model, so
pixel centers are at integers, as in crossview). ``type`` is ``"hd"``, ``"vga"``,
``"kinect-color"`` or ``"kinect-depth"``; :func:`read_panoptic` keeps the types asked for.
Other keys (``panel``, ``node``, ...) are ignored.

Errors: RigFormatError for a missing or non-JSON file or no ``cameras`` list; CalibrationError
naming the camera, the field and the file for a missing ``name``/``resolution``/``K``/``R``/``t``,
a resolution that is not ``[w, h]``, no camera of the requested types, duplicate names, and
all that Camera rejects (``distCoef`` errors are reported as field ``"dist"``).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np

from crossview.errors import CalibrationError
from crossview.formats.projection import build_camera, build_rig, read_json_object
from crossview.geometry.camera import Camera
from crossview.geometry.rig import Rig

CAMERA_TYPES = ("hd", "vga", "kinect-color", "kinect-depth")


def _camera(entry, index: int, source: str) -> Camera:
    if not isinstance(entry, dict):
        raise CalibrationError(f"#{index}", "cameras", "each camera must be an object", source)
    name = entry.get("name")
    if not isinstance(name, str) or not name:
        raise CalibrationError(f"#{index}", "name", "missing", source)
    for key in ("resolution", "K", "R", "t"):
        if key not in entry:
            raise CalibrationError(name, key, "missing", source)
    resolution = entry["resolution"]
    if not isinstance(resolution, (list, tuple)) or len(resolution) != 2:
        raise CalibrationError(name, "resolution", f"expected [width, height], got {resolution!r}", source)
    t = entry["t"]
    try:
        t = np.asarray(t, dtype=np.float64)
        t = t.reshape(-1) if t.size == 3 else t  # stored as a 3x1 column
    except (TypeError, ValueError):
        pass  # Camera reports it
    return build_camera(name, K=entry["K"], R=entry["R"], t=t, width=resolution[0], height=resolution[1],
                        dist=entry.get("distCoef", []), source=source)


def read_panoptic(path: str | Path, types: str | Sequence[str] | None = None) -> Rig:
    """Read a Panoptic calibration file; ``types`` (e.g. ``"hd"``) keeps only those cameras."""
    path = Path(path)
    source = str(path)
    data = read_json_object(path, "cameras")
    wanted = {types} if isinstance(types, str) else set(types) if types is not None else None
    entries = [(i, e) for i, e in enumerate(data["cameras"])
               if wanted is None or (isinstance(e, dict) and e.get("type") in wanted)]
    if not entries:
        raise CalibrationError(None, "type", f"no camera of type {sorted(wanted)} "
                               f"(types in file: {sorted({str(e.get('type')) for e in data['cameras'] if isinstance(e, dict)})})",
                               source)
    cameras = [_camera(e, i, source) for i, e in entries]
    name = str(data.get("calibName") or path.stem.removeprefix("calibration_"))
    return build_rig(name, cameras, source)


def write_panoptic(cameras: Rig | list[Camera], path: str | Path, camera_type: str = "hd") -> Path:
    """Write cameras in the Panoptic layout (5 distortion coefficients, zero when pinhole)."""
    out = []
    for cam in cameras:
        if cam.dist.size > 5 and np.any(cam.dist[5:] != 0):
            raise CalibrationError(cam.name, "dist", "Panoptic files hold 5 coefficients (k1 k2 p1 p2 k3)")
        dist = np.zeros(5)
        dist[: min(cam.dist.size, 5)] = cam.dist[:5]
        out.append({"name": cam.name, "type": camera_type, "resolution": [cam.width, cam.height],
                    "K": cam.K.tolist(), "distCoef": dist.tolist(), "R": cam.R.tolist(),
                    "t": cam.t.reshape(3, 1).tolist()})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"calibName": path.stem.removeprefix("calibration_"), "cameras": out}, indent=1))
    return path
