"""OpenCV FileStorage calibration files (YAML ``.yaml``/``.yml`` and XML ``.xml``), via cv2.FileStorage.

Accepted keys for one camera (the first key of each row that is present wins):

=================  ===================================================================
field              keys
=================  ===================================================================
name               ``name``, ``camera_name`` (default: the node's key, or the file stem)
K (3x3)            ``camera_matrix``, ``cameraMatrix``, ``K``, ``intrinsic_matrix``
dist (4/5/8/12/14) ``distortion_coefficients``, ``dist_coeffs``, ``distCoeffs``, ``dist``, ``D``
                   (optional; absent means none)
R (3x3)            ``R``, ``rotation_matrix``; or a Rodrigues vector ``rvec``,
                   ``rotation_vector``. World-to-camera. ``R`` wins when both are present.
t (3)              ``t``, ``T``, ``tvec``, ``translation_vector``, ``translation``
width, height      ``image_width`` and ``image_height``, ``width`` and ``height``, or
                   ``image_size`` = [width, height]
=================  ===================================================================

Matrices may be ``!!opencv-matrix`` nodes or plain (nested) sequences.

Layouts: the root holds one camera's keys (one camera); or ``cameras`` is a sequence of camera
maps (names from their ``name`` key, else ``camera<i>``); or ``cameras`` is a map of camera
nodes; or the root's map nodes are cameras, named by their keys (any node holding a K key).

Errors: RigFormatError when the file is missing, unparsable or holds no camera; CalibrationError
naming the camera, the field and the file for a missing field (``"R"`` covers a missing
rotation, ``"width"`` a missing size), a bad ``rvec`` and everything Camera rejects.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from crossview.errors import CalibrationError, RigFormatError
from crossview.formats.projection import build_camera, build_rig
from crossview.geometry.camera import Camera
from crossview.geometry.rig import Rig

SUFFIXES = (".yaml", ".yml", ".xml")
NAME_KEYS = ("name", "camera_name")
K_KEYS = ("camera_matrix", "cameraMatrix", "K", "intrinsic_matrix")
DIST_KEYS = ("distortion_coefficients", "dist_coeffs", "distCoeffs", "dist", "D")
R_KEYS = ("R", "rotation_matrix")
RVEC_KEYS = ("rvec", "rotation_vector")
T_KEYS = ("t", "T", "tvec", "translation_vector", "translation")
WIDTH_KEYS = ("image_width", "width")
HEIGHT_KEYS = ("image_height", "height")


def _value(node):
    """A FileNode as Python: numpy array for matrices, lists for sequences, float or str."""
    if node.isMap():
        matrix = node.mat()
        if matrix is None:
            if "data" in node.keys() and node.getNode("data").size() == 0:
                return np.zeros(0)  # an empty matrix (OpenCV writes 1x0 for "no distortion")
            raise ValueError("a map where a matrix or number was expected")
        return np.asarray(matrix, dtype=np.float64)
    if node.isSeq():
        return [_value(node.at(i)) for i in range(node.size())]
    if node.isString():
        return node.string()
    if node.isInt() or node.isReal():
        return node.real()
    return None


class _CameraNode:
    """Key look-up over one camera's FileNode, reporting errors against that camera."""

    def __init__(self, node, name: str, source: str):
        self.node, self.name, self.source = node, name, source
        self.keys = set(node.keys()) if node.isMap() else set()

    def get(self, keys: tuple[str, ...], field: str, required: bool = True):
        for key in keys:
            if key in self.keys:
                try:
                    return _value(self.node.getNode(key))
                except Exception as exc:  # ValueError from _value, cv2.error from OpenCV
                    raise CalibrationError(self.name, field, f"key {key!r} unreadable ({exc})", self.source) from None
        if required:
            raise CalibrationError(self.name, field, f"missing (expected one of {', '.join(keys)})", self.source)
        return None


def _camera(node, default_name: str, source: str) -> Camera:
    import cv2

    probe = _CameraNode(node, default_name, source)
    name = probe.get(NAME_KEYS, "name", required=False)
    name = str(name) if name is not None else default_name
    cam = _CameraNode(node, name, source)
    K = cam.get(K_KEYS, "K")
    dist = cam.get(DIST_KEYS, "dist", required=False)
    R = cam.get(R_KEYS, "R", required=False)
    if R is None:
        rvec = cam.get(RVEC_KEYS, "R")  # missing both: the error names the rotation
        rvec = np.asarray(rvec, dtype=np.float64).reshape(-1)
        if rvec.size != 3 or not np.all(np.isfinite(rvec)):
            raise CalibrationError(name, "rvec", f"expected a finite 3-vector, got {rvec.tolist()}", source)
        R = cv2.Rodrigues(rvec.reshape(3, 1))[0]
    t = cam.get(T_KEYS, "t")
    width = cam.get(WIDTH_KEYS, "width", required=False)
    height = cam.get(HEIGHT_KEYS, "height", required=False)
    if width is None or height is None:
        size = cam.get(("image_size",), "width", required=False)
        if size is None:
            raise CalibrationError(name, "width", "missing image size (image_width and image_height, "
                                   "or image_size = [width, height])", source)
        size = np.asarray(size, dtype=np.float64).reshape(-1)
        if size.size != 2:
            raise CalibrationError(name, "width", f"image_size must be [width, height], got {size.tolist()}", source)
        width, height = size
    return build_camera(name, K=K, R=R, t=_column_to_vector(t), width=_integer(width),
                        height=_integer(height), dist=dist, source=source)


def _column_to_vector(value):
    """OpenCV stores t as a 3x1 matrix; Camera wants a 3-vector. Anything else passes through
    for Camera to report."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return value
    return array.reshape(-1) if array.size == 3 else array


def _integer(value):
    # FileStorage reads every number as a float; Camera checks that it is integral and positive.
    return int(value) if isinstance(value, float) and value.is_integer() else value


def _open(path: Path):
    import cv2

    if not path.is_file():
        raise RigFormatError(f"{path}: no such calibration file")
    try:
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:
        cause = exc.__cause__ or exc
        raise RigFormatError(f"{path}: not a readable OpenCV FileStorage file ({str(cause).strip()})") from None
    if not storage.isOpened():
        raise RigFormatError(f"{path}: not a readable OpenCV FileStorage file")
    return storage


def read_opencv(path: str | Path) -> Rig:
    """Read one or several cameras from an OpenCV YAML/XML file (layouts: module docstring)."""
    path = Path(path)
    source = str(path)
    storage = _open(path)
    try:
        root = storage.root()
        keys = list(root.keys()) if root.isMap() else []
        if any(k in keys for k in K_KEYS):
            cameras = [_camera(root, path.stem, source)]
        elif "cameras" in keys and root.getNode("cameras").isSeq():
            seq = root.getNode("cameras")
            cameras = [_camera(seq.at(i), f"camera{i}", source) for i in range(seq.size())]
        else:
            parent = root.getNode("cameras") if "cameras" in keys and root.getNode("cameras").isMap() else root
            cameras = []
            for key in parent.keys():
                node = parent.getNode(key)
                if node.isMap() and any(k in node.keys() for k in K_KEYS):
                    cameras.append(_camera(node, key, source))
        if not cameras:
            raise RigFormatError(f"{path}: no camera found (expected one of {', '.join(K_KEYS)} at the "
                                 "root, a 'cameras' sequence or map, or camera nodes)")
    finally:
        storage.release()
    return build_rig(path.stem, cameras, source)


def write_opencv(cameras: Rig | list[Camera], path: str | Path) -> Path:
    """Write cameras as YAML or XML (by suffix). One camera: its keys at the root; several: a
    ``cameras`` sequence. Values are written in full double precision."""
    import cv2

    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise RigFormatError(f"{path}: OpenCV files end in {', '.join(SUFFIXES)}")
    cameras = list(cameras)
    path.parent.mkdir(parents=True, exist_ok=True)
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)

    def write_camera(cam: Camera) -> None:
        storage.write("name", cam.name)
        storage.write("image_width", cam.width)
        storage.write("image_height", cam.height)
        storage.write("camera_matrix", cam.K)
        if cam.dist.size:
            storage.write("distortion_coefficients", cam.dist.reshape(1, -1))
        storage.write("R", cam.R)
        storage.write("t", cam.t.reshape(3, 1))

    if len(cameras) == 1:
        write_camera(cameras[0])
    else:
        storage.startWriteStruct("cameras", cv2.FileNode_SEQ)
        for cam in cameras:
            storage.startWriteStruct("", cv2.FileNode_MAP)
            write_camera(cam)
            storage.endWriteStruct()
        storage.endWriteStruct()
    storage.release()
    return path
