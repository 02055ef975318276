"""nerfstudio / instant-ngp ``transforms.json``.

Fields, at the top level (shared by every frame) or in a frame (overriding the shared value):

- ``camera_model``: ``OPENCV`` (default), ``PINHOLE`` or ``SIMPLE_PINHOLE``. Anything else
  (``OPENCV_FISHEYE``, ``EQUIRECTANGULAR``, ``FISHEYE624``) is an unknown distortion model:
  CalibrationError field ``"camera_model"``.
- ``fl_x``, ``fl_y`` (``fl_y`` defaults to ``fl_x``), ``cx``, ``cy``, ``w``, ``h``. Without
  ``fl_x``, the NeRF-synthetic ``camera_angle_x`` gives ``fl_x = w / (2 tan(angle / 2))`` and
  the principal point defaults to the image center.
- ``k1 k2 k3 k4 p1 p2`` (absent = 0) map to OpenCV ``k1 k2 p1 p2 k3``. nerfstudio's ``k4`` is a
  polynomial ``r^8`` term OpenCV does not have: a non-zero ``k4`` raises field ``"k4"``.
- ``frames``: ``[{"file_path": ..., "transform_matrix": 4x4 (or 3x4) camera-to-world}]``, the
  camera in OpenGL axes (x right, y up, z back). The camera is named by the file_path stem.

nerfstudio, like COLMAP, puts the top-left pixel's center at (0.5, 0.5), so ``cx`` and ``cy``
shift by -0.5 (crossview: (0, 0)). The world is the file's; with ``original_world=True`` the
file's ``applied_transform`` (the axis change ns-process-data applied to the COLMAP world, a
3x4 rigid transform) is undone.

Errors: RigFormatError for a missing or non-JSON file or no ``frames`` list; CalibrationError
naming the frame's camera, the field and the file otherwise (a missing or non-numeric value,
a bad ``transform_matrix`` shape or bottom row, and all that Camera rejects; R and t errors say
they come from transform_matrix).
"""
from __future__ import annotations

import json
import math
from pathlib import Path, PurePosixPath

import numpy as np

from crossview.errors import CalibrationError
from crossview.formats.projection import build_camera, build_rig, read_json_object
from crossview.geometry.camera import Camera
from crossview.geometry.rig import Rig

PIXEL_OFFSET = 0.5
MODELS = ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE")
# OpenGL camera axes to OpenCV's: flip y and z.
GL_TO_CV = np.diag([1.0, -1.0, -1.0])


class _Fields:
    """A frame's value for a key, else the file's, reporting errors against the frame's camera."""

    def __init__(self, frame: dict, shared: dict, camera: str, source: str):
        self.frame, self.shared, self.camera, self.source = frame, shared, camera, source

    def raw(self, key: str, default=None):
        return self.frame.get(key, self.shared.get(key, default))

    def number(self, key: str, default: float | None = None) -> float:
        value = self.raw(key, default)
        if value is None:
            raise CalibrationError(self.camera, key, "missing", self.source)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CalibrationError(self.camera, key, f"not a number: {value!r}", self.source)
        return float(value)


def _pose(matrix, camera: str, source: str) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera (R, t) in OpenCV axes from an OpenGL camera-to-world matrix."""
    try:
        M = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(camera, "transform_matrix", f"not numeric ({exc})", source) from None
    if M.shape not in ((4, 4), (3, 4)):
        raise CalibrationError(camera, "transform_matrix", f"expected shape (4, 4), got {M.shape}", source)
    if M.shape == (4, 4) and np.all(np.isfinite(M[3])) and np.abs(M[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise CalibrationError(camera, "transform_matrix", f"bottom row must be [0, 0, 0, 1], got {M[3].tolist()}", source)
    R_cam_to_world = M[:3, :3] @ GL_TO_CV
    R = R_cam_to_world.T
    with np.errstate(invalid="ignore", over="ignore"):  # NaN/inf reach Camera, which names them
        return R, -R @ M[:3, 3]


def _undo_applied_transform(matrix, applied, camera: str, source: str) -> np.ndarray:
    """``A^-1 M``: the camera-to-world matrix in the world before ``applied_transform``."""
    A = np.asarray(applied, dtype=np.float64)
    if A.shape not in ((3, 4), (4, 4)) or not np.all(np.isfinite(A)) \
            or np.abs(A[:3, :3] @ A[:3, :3].T - np.eye(3)).max() > 1e-6:
        raise CalibrationError(camera, "applied_transform", "expected a rigid 3x4 transform", source)
    A4 = np.vstack([A[:3], [0, 0, 0, 1]])
    M = np.asarray(matrix, dtype=np.float64)
    M4 = np.vstack([M[:3], [0, 0, 0, 1]]) if M.shape in ((3, 4), (4, 4)) else M
    return np.linalg.solve(A4, M4)


def _camera(frame: dict, shared: dict, index: int, source: str, original_world: bool) -> Camera:
    if not isinstance(frame, dict):
        raise CalibrationError(f"#{index}", "frames", "each frame must be an object", source)
    file_path = frame.get("file_path")
    if not isinstance(file_path, str) or not file_path:
        raise CalibrationError(f"#{index}", "file_path", "missing", source)
    name = PurePosixPath(file_path).stem
    fields = _Fields(frame, shared, name, source)

    model = fields.raw("camera_model", "OPENCV")
    if model not in MODELS:
        raise CalibrationError(name, "camera_model", f"unknown distortion model {model!r} "
                               f"(supported: {', '.join(MODELS)})", source)
    w, h = fields.number("w"), fields.number("h")
    if fields.raw("fl_x") is None and fields.raw("camera_angle_x") is not None:
        fx = w / (2 * math.tan(fields.number("camera_angle_x") / 2))
        fy = fields.number("fl_y", fx)
        cx, cy = fields.number("cx", w / 2), fields.number("cy", h / 2)
    else:
        fx = fields.number("fl_x")
        fy = fields.number("fl_y", fx)
        cx, cy = fields.number("cx"), fields.number("cy")
    K = np.array([[fx, 0, cx - PIXEL_OFFSET], [0, fy, cy - PIXEL_OFFSET], [0, 0, 1]])

    k1, k2, k3, k4, p1, p2 = (fields.number(k, 0.0) for k in ("k1", "k2", "k3", "k4", "p1", "p2"))
    if k4 != 0:
        raise CalibrationError(name, "k4", "nerfstudio's k4 (an r^8 term) has no OpenCV equivalent", source)
    dist = np.array([k1, k2, p1, p2, k3])

    if "transform_matrix" not in frame:
        raise CalibrationError(name, "transform_matrix", "missing", source)
    matrix = frame["transform_matrix"]
    if original_world and shared.get("applied_transform") is not None:
        matrix = _undo_applied_transform(matrix, shared["applied_transform"], name, source)
    R, t = _pose(matrix, name, source)
    try:
        return build_camera(name, K=K, R=R, t=t, width=_integral(w), height=_integral(h), dist=dist, source=source)
    except CalibrationError as exc:
        if exc.field in ("R", "t"):
            raise CalibrationError(name, exc.field, f"{exc.problem} (from transform_matrix)", source) from None
        raise


def _integral(value: float):
    return int(value) if value.is_integer() else value


def read_nerfstudio(path: str | Path, original_world: bool = False) -> Rig:
    """Read a ``transforms.json`` (or the folder holding it) into a Rig, one camera per frame."""
    path = Path(path)
    if path.is_dir():
        path = path / "transforms.json"
    source = str(path)
    data = read_json_object(path, "frames")
    cameras = [_camera(frame, data, i, source, original_world) for i, frame in enumerate(data["frames"])]
    return build_rig(path.parent.name or path.stem, cameras, source)


def write_nerfstudio(cameras: Rig | list[Camera], path: str | Path, image_suffix: str = ".png") -> Path:
    """Write ``transforms.json`` with per-frame intrinsics (file paths ``images/<camera><suffix>``)."""
    frames = []
    for cam in cameras:
        dist = np.zeros(5)
        if cam.dist.size > 5 and np.any(cam.dist[5:] != 0):
            raise CalibrationError(cam.name, "dist", "nerfstudio's OPENCV model has only k1 k2 k3 p1 p2")
        if abs(cam.K[0, 1]) > 1e-12:
            raise CalibrationError(cam.name, "K", "nerfstudio has no skew")
        dist[: min(cam.dist.size, 5)] = cam.dist[:5]
        k1, k2, p1, p2, k3 = dist
        c2w = np.eye(4)
        c2w[:3, :3] = cam.R.T @ GL_TO_CV
        c2w[:3, 3] = cam.center
        frames.append({"file_path": f"images/{cam.name}{image_suffix}", "transform_matrix": c2w.tolist(),
                       "fl_x": cam.K[0, 0], "fl_y": cam.K[1, 1],
                       "cx": cam.K[0, 2] + PIXEL_OFFSET, "cy": cam.K[1, 2] + PIXEL_OFFSET,
                       "w": cam.width, "h": cam.height,
                       "k1": k1, "k2": k2, "k3": k3, "k4": 0.0, "p1": p1, "p2": p2})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"camera_model": "OPENCV", "frames": frames}, indent=1))
    return path
