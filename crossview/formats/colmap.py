"""COLMAP text models: ``cameras.txt`` + ``images.txt`` (``points3D.txt`` is not needed).

cameras.txt, one line per camera model: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]``, with

=============== ==================================== ================================
MODEL           PARAMS                               OpenCV dist (k1 k2 p1 p2 [k3 k4 k5 k6])
=============== ==================================== ================================
SIMPLE_PINHOLE  f cx cy                              none
PINHOLE         fx fy cx cy                          none
SIMPLE_RADIAL   f cx cy k                            k 0 0 0
RADIAL          f cx cy k1 k2                        k1 k2 0 0
OPENCV          fx fy cx cy k1 k2 p1 p2              k1 k2 p1 p2
FULL_OPENCV     fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6  k1 k2 p1 p2 k3 k4 k5 k6
=============== ==================================== ================================

Any other model (the fisheye ones, FOV, THIN_PRISM_FISHEYE, ...) raises CalibrationError with
field ``"model"``. COLMAP puts the center of the top-left pixel at (0.5, 0.5); crossview puts it
at (0, 0), so ``cx`` and ``cy`` are shifted by -0.5 on reading (and +0.5 on writing).

images.txt, two lines per image: ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME``, then the 2D
points line (ignored, may be empty). ``(QW, QX, QY, QZ)`` is the world-to-camera rotation as a
Hamilton quaternion and ``T`` the translation. A quaternion must have norm 1 within
:data:`QUATERNION_TOLERANCE` (it is then normalised), else CalibrationError field ``"qvec"``.
Each image becomes one camera, named by NAME without its extension (``IMG_0001.JPG`` ->
``IMG_0001``); that must be a name (crossview.names), so an image in a subfolder
(``cam0/0001.jpg`` -> ``cam0/0001``) raises field ``"name"``: flatten such names
(``cam0_0001.jpg``) before importing. An unknown CAMERA_ID raises field ``"camera_id"``.

Lines starting with ``#`` are comments. Unparsable lines raise RigFormatError.
"""
from __future__ import annotations

from pathlib import Path, PurePosixPath

import numpy as np

from crossview.errors import CalibrationError, RigFormatError
from crossview.formats.projection import build_camera, build_rig, read_text
from crossview.geometry.camera import Camera
from crossview.geometry.rig import Rig

# |q| may differ from 1 by this much (printed decimals); a larger error means a corrupt file.
QUATERNION_TOLERANCE = 1e-5
COLMAP_PIXEL_OFFSET = 0.5

# model -> (parameter names, positions in OpenCV's k1 k2 p1 p2 k3 k4 k5 k6 of the distortion
# parameters that follow the intrinsics)
MODELS: dict[str, tuple[tuple[str, ...], tuple[int, ...]]] = {
    "SIMPLE_PINHOLE": (("f", "cx", "cy"), ()),
    "PINHOLE": (("fx", "fy", "cx", "cy"), ()),
    "SIMPLE_RADIAL": (("f", "cx", "cy", "k"), (0,)),
    "RADIAL": (("f", "cx", "cy", "k1", "k2"), (0, 1)),
    "OPENCV": (("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"), (0, 1, 2, 3)),
    "FULL_OPENCV": (("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
                    (0, 1, 2, 3, 4, 5, 6, 7)),
}


def _data_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if not line.lstrip().startswith("#")]


def _intrinsics(model: str, params: np.ndarray, camera: str, source: str) -> tuple[np.ndarray, np.ndarray]:
    """(K, dist) in crossview's pixel convention from COLMAP ``params``."""
    if model not in MODELS:
        raise CalibrationError(camera, "model", f"unknown COLMAP camera model {model!r} "
                               f"(supported: {', '.join(MODELS)})", source)
    names, dist_slots = MODELS[model]
    if params.size != len(names):
        raise CalibrationError(camera, "params", f"{model} takes {len(names)} parameters "
                               f"({' '.join(names)}), got {params.size}", source)
    if names[0] == "f":
        fx = fy = params[0]
        cx, cy = params[1:3]
        rest = params[3:]
    else:
        fx, fy, cx, cy = params[:4]
        rest = params[4:]
    K = np.array([[fx, 0, cx - COLMAP_PIXEL_OFFSET], [0, fy, cy - COLMAP_PIXEL_OFFSET], [0, 0, 1]])
    dist = np.zeros(4 if len(dist_slots) <= 4 else 8) if dist_slots else np.zeros(0)
    for slot, value in zip(dist_slots, rest):
        dist[slot] = value
    return K, dist


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of the unit Hamilton quaternion ``q = (w, x, y, z)``."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of a rotation ``R`` (3, 3)."""
    # Largest-component method: stable for every rotation, including 180 degrees.
    trace = np.trace(R)
    candidates = np.array([trace, R[0, 0], R[1, 1], R[2, 2]])
    i = int(np.argmax(candidates))
    if i == 0:
        w = np.sqrt(1 + trace) / 2
        q = np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)])
    else:
        j, k = (i % 3) + 1, ((i + 1) % 3) + 1
        a, b, c = i - 1, j - 1, k - 1
        v = np.sqrt(1 + R[a, a] - R[b, b] - R[c, c]) / 2
        q = np.zeros(4)
        q[i] = v
        q[0] = (R[c, b] - R[b, c]) / (4 * v)
        q[j] = (R[b, a] + R[a, b]) / (4 * v)
        q[k] = (R[c, a] + R[a, c]) / (4 * v)
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def _model_folder(path: Path) -> Path:
    if path.is_dir():
        return path
    if path.name in ("cameras.txt", "images.txt"):
        return path.parent
    raise RigFormatError(f"{path}: a COLMAP text model is a folder with cameras.txt and images.txt")


def read_colmap_text(path: str | Path) -> Rig:
    """Read a COLMAP text model (the folder, or its cameras.txt or images.txt) into a Rig."""
    folder = _model_folder(Path(path))
    cameras_path, images_path = folder / "cameras.txt", folder / "images.txt"
    intrinsics: dict[int, tuple[np.ndarray, np.ndarray, int, int]] = {}
    source = str(cameras_path)
    for line in _data_lines(read_text(cameras_path)):
        tokens = line.split()
        if not tokens:
            continue
        if len(tokens) < 4:
            raise RigFormatError(f"{cameras_path}: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]', got {line!r}")
        try:
            camera_id = int(tokens[0])
            width, height = int(tokens[2]), int(tokens[3])
            params = np.array([float(v) for v in tokens[4:]])
        except ValueError as exc:
            raise RigFormatError(f"{cameras_path}: unparsable camera line {line!r} ({exc})") from None
        label = f"camera_id {camera_id}"
        K, dist = _intrinsics(tokens[1], params, label, source)
        intrinsics[camera_id] = (K, dist, width, height)

    source = str(images_path)
    lines = _data_lines(read_text(images_path))
    cameras: list[Camera] = []
    i = 0
    while i < len(lines):
        line = lines[i].strip()
        if not line:
            i += 1
            continue
        i += 2  # this image line and its 2D points line
        tokens = line.split(maxsplit=9)
        if len(tokens) != 10:
            raise RigFormatError(f"{images_path}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', got {line!r}")
        name = str(PurePosixPath(tokens[9].strip()).with_suffix(""))
        try:
            q = np.array([float(v) for v in tokens[1:5]])
            t = np.array([float(v) for v in tokens[5:8]])
            camera_id = int(tokens[8])
        except ValueError as exc:
            raise RigFormatError(f"{images_path}: unparsable image line {line!r} ({exc})") from None
        norm = np.linalg.norm(q)
        if not np.isfinite(norm) or abs(norm - 1) > QUATERNION_TOLERANCE:
            raise CalibrationError(name, "qvec", f"quaternion {q.tolist()} has norm {norm:.6g}, "
                                   f"expected 1 (within {QUATERNION_TOLERANCE:g})", source)
        if camera_id not in intrinsics:
            raise CalibrationError(name, "camera_id", f"camera {camera_id} is not in cameras.txt", source)
        K, dist, width, height = intrinsics[camera_id]
        cameras.append(build_camera(name, K=K, R=quaternion_to_rotation(q / norm), t=t,
                                    width=width, height=height, dist=dist, source=source))
    if not cameras:
        raise RigFormatError(f"{images_path}: no images")
    return build_rig(_model_name(folder), cameras, source)


def _model_name(folder: Path) -> str:
    """The project's name for ``<project>/sparse/0``; else the folder's name."""
    for part in reversed(folder.resolve().parts):
        if part != "sparse" and not part.isdigit() and part != "/":
            return part
    return "colmap"


def _colmap_camera_line(camera_id: int, cam: Camera) -> str:
    fx, fy = cam.K[0, 0], cam.K[1, 1]
    cx, cy = cam.K[0, 2] + COLMAP_PIXEL_OFFSET, cam.K[1, 2] + COLMAP_PIXEL_OFFSET
    if abs(cam.K[0, 1]) > 1e-12:
        raise CalibrationError(cam.name, "K", "COLMAP models have no skew")
    dist = np.zeros(8)
    if cam.dist.size > 8 and np.any(cam.dist[8:] != 0):
        raise CalibrationError(cam.name, "dist", f"COLMAP has no model for {cam.dist.size} OpenCV coefficients")
    dist[: min(cam.dist.size, 8)] = cam.dist[:8]
    if not np.any(dist):
        model, params = "PINHOLE", [fx, fy, cx, cy]
    elif not np.any(dist[4:]):
        model, params = "OPENCV", [fx, fy, cx, cy, *dist[:4]]
    else:
        model, params = "FULL_OPENCV", [fx, fy, cx, cy, *dist]
    return f"{camera_id} {model} {cam.width} {cam.height} " + " ".join(f"{v:.17g}" for v in params)


def write_colmap_text(cameras: Rig | list[Camera], folder: str | Path, image_suffix: str = ".png") -> Path:
    """Write ``cameras.txt``, ``images.txt`` (no 2D points) and an empty ``points3D.txt``.

    One COLMAP camera per crossview camera; image names are ``<camera><image_suffix>``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    camera_lines = ["# CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]"]
    image_lines = ["# IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME", "# POINTS2D[] as (X, Y, POINT3D_ID)"]
    for i, cam in enumerate(cameras, start=1):
        camera_lines.append(_colmap_camera_line(i, cam))
        pose = [*rotation_to_quaternion(cam.R), *cam.t]
        image_lines.append(f"{i} " + " ".join(f"{v:.17g}" for v in pose) + f" {i} {cam.name}{image_suffix}")
        image_lines.append("")
    (folder / "cameras.txt").write_text("\n".join(camera_lines) + "\n")
    (folder / "images.txt").write_text("\n".join(image_lines) + "\n")
    (folder / "points3D.txt").write_text("# POINT3D_ID X Y Z R G B ERROR TRACK[]\n")
    return folder
