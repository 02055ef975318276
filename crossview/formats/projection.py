"""3x4 projection matrices, and the validated construction every calibration reader shares.

A projection matrix ``P ~ K [R | t]`` (docs/architecture.md convention, ``x ~ P X``) is defined up to a
non-zero scale, possibly negative. :func:`decompose_projection` recovers ``K`` (upper
triangular, positive focal lengths, ``K[2,2] = 1``), a proper rotation ``R`` and ``t`` by an RQ
decomposition of the left 3x3 block (Hartley and Zisserman, Sec. 6.2.4).

Text file format (:func:`read_projection_txt`): twelve numbers, row-major, whitespace separated
over any number of lines; ``#`` starts a comment; an optional first line ``CONTOUR`` (the
PMVS/VisualSFM ``txt/*.txt`` files) is skipped. The file has no image size, so the caller
passes ``width`` and ``height``.

Shared helpers (used by every reader in this package):

- :func:`build_camera` constructs a :class:`Camera` and stamps the source file on any
  :class:`CalibrationError`. Rotations stored as printed decimals are rarely orthonormal to
  1e-6 (the Middlebury files are off by 1.5e-6), so a rotation whose ``|R R^T - I|`` is at most
  :data:`PRINTED_ROTATION_TOLERANCE` (1e-5) and whose determinant is positive is replaced by
  the nearest rotation (SVD); anything further off reaches Camera unchanged and is rejected.
- :func:`build_rig` does the same for a :class:`Rig` (duplicate camera names).
- :func:`read_text` and :func:`read_json_object` read a calibration file, or say why it cannot be read.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable

import numpy as np

from crossview.errors import CalibrationError, RigFormatError
from crossview.geometry.camera import Camera
from crossview.geometry.rig import Rig
from crossview.names import name_from

# Readers snap a rotation to the nearest one when it is this close (max |R R^T - I|): decimal
# text loses precision, and 1e-5 is still ten times tighter than any real calibration error.
PRINTED_ROTATION_TOLERANCE = 1e-5


# --------------------------------------------------------------------------- shared helpers
def nearest_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation closest to ``R`` (3, 3) in Frobenius norm: ``U V^T`` of its SVD."""
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def _snap_rotation(R) -> object:
    """Nearest rotation when ``R`` is a rotation up to printing precision, else ``R`` unchanged
    (so that Camera's own check reports what is wrong with it)."""
    try:
        array = np.asarray(R, dtype=np.float64)
    except (TypeError, ValueError):
        return R
    if array.size != 9 or array.ndim > 2 or not np.all(np.isfinite(array)):
        return R
    array = array.reshape(3, 3)
    if np.abs(array @ array.T - np.eye(3)).max() > PRINTED_ROTATION_TOLERANCE or np.linalg.det(array) <= 0:
        return R
    return nearest_rotation(array)


def build_camera(name: str, *, K, R, t, width, height, dist=(), source: str | Path | None = None) -> Camera:
    """A validated :class:`Camera`; a :class:`CalibrationError` names ``source``."""
    origin = str(source) if source else None
    try:
        dist = np.asarray(dist if dist is not None else [], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(name, "dist", f"not numeric ({exc})", origin) from None
    try:
        return Camera(name=name, K=K, R=_snap_rotation(R), t=t, width=width, height=height, dist=dist)
    except CalibrationError as exc:
        raise CalibrationError(exc.camera, exc.field, exc.problem, origin) from None


def build_rig(name: str, cameras: Iterable[Camera], source: str | Path | None = None) -> Rig:
    """A :class:`Rig` of ``cameras``; duplicate or missing cameras raise naming ``source``.

    ``name`` is what the reader calls the rig, most often its file's or folder's name: it is made
    a name (:func:`crossview.names.name_from`, ``My Scan`` -> ``My-Scan``), as the rig's name is
    only a label of the file. Camera names are never changed: one that is not a name is refused.
    """
    try:
        return Rig(name_from(name), tuple(cameras))
    except CalibrationError as exc:
        raise CalibrationError(exc.camera, exc.field, exc.problem, str(source) if source else None) from None


def read_text(path: str | Path) -> str:
    """The file's text, or :class:`RigFormatError` when it is missing or not text."""
    path = Path(path)
    if not path.is_file():
        raise RigFormatError(f"{path}: no such calibration file")
    try:
        return path.read_text()
    except UnicodeDecodeError as exc:
        raise RigFormatError(f"{path}: not a text file ({exc})") from None


def read_json_object(path: str | Path, list_field: str) -> dict:
    """The file's JSON, an object with a list ``list_field``; else :class:`RigFormatError` saying which."""
    try:
        data = json.loads(read_text(path))
    except json.JSONDecodeError as exc:
        raise RigFormatError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get(list_field), list):
        raise RigFormatError(f"{path}: expected an object with a {list_field!r} list")
    return data


# --------------------------------------------------------------------------- decomposition
def decompose_projection(P, camera: str = "camera", source: str | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split ``P`` (3, 4), ``P = s K [R | t]`` for any ``s != 0``, into ``K, R, t``.

    Returns K (3, 3) upper triangular with positive diagonal and ``K[2,2] = 1``, R (3, 3) with
    ``det R = +1``, t (3,). The sign of ``s`` is recovered from ``det P[:, :3]`` (``det K > 0``
    and ``det R = +1`` force ``sign(det(sK R)) = sign(s)``).
    Raises CalibrationError (field ``"P"``) for a wrong shape, NaN/inf or a singular 3x3 block.
    """
    try:
        P = np.asarray(P, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(camera, "P", f"not numeric ({exc})", source) from None
    if P.shape != (3, 4):
        if P.size == 12 and P.ndim <= 1:
            P = P.reshape(3, 4)
        else:
            raise CalibrationError(camera, "P", f"expected shape (3, 4), got {P.shape}", source)
    if not np.all(np.isfinite(P)):
        raise CalibrationError(camera, "P", "contains NaN or infinite values", source)
    M = P[:, :3]
    det = np.linalg.det(M)
    scale = np.abs(M).max()
    if scale == 0 or abs(det) <= 1e-12 * scale**3:
        raise CalibrationError(camera, "P", "left 3x3 block is singular: not a finite camera", source)
    if det < 0:
        P = -P
        M = P[:, :3]
    # RQ via QR of the row-reversed transpose: with J the exchange matrix, (J M)^T = Q U gives
    # M = (J U^T J)(J Q^T), an upper-triangular times orthonormal factorisation.
    J = np.eye(3)[::-1]
    Q, U = np.linalg.qr((J @ M).T)
    K = J @ U.T @ J
    R = J @ Q.T
    # Make the diagonal of K positive; D = D^-1 keeps the product.
    D = np.diag(np.sign(np.diag(K)))
    K, R = K @ D, D @ R
    t = np.linalg.solve(K, P[:, 3])
    K = K / K[2, 2]
    # Rounding leaves ~1e-16 below the diagonal; Camera requires exact structure there.
    K[1, 0] = K[2, 0] = K[2, 1] = 0.0
    return K, R, t


def camera_from_projection(name: str, P, width: int, height: int, dist=(), source: str | None = None) -> Camera:
    """The :class:`Camera` with ``K [R | t] ~ P`` (3, 4) and the given image size."""
    K, R, t = decompose_projection(P, name, source)
    return build_camera(name, K=K, R=R, t=t, width=width, height=height, dist=dist, source=source)


# --------------------------------------------------------------------------- text files
def read_projection_txt(path: str | Path, width: int, height: int, name: str | None = None) -> Camera:
    """Read a text file of one 3x4 projection matrix (module docstring). Name: file stem."""
    path = Path(path)
    name = name or path.stem
    tokens: list[str] = []
    for i, line in enumerate(read_text(path).splitlines()):
        line = line.split("#", 1)[0].strip()
        if i == 0 and line.upper() == "CONTOUR":
            continue
        tokens.extend(line.split())
    try:
        values = np.array([float(v) for v in tokens])
    except ValueError as exc:
        raise RigFormatError(f"{path}: not a list of numbers ({exc})") from None
    if values.size != 12:
        raise CalibrationError(name, "P", f"expected 12 numbers (a 3x4 matrix), got {values.size}", str(path))
    return camera_from_projection(name, values.reshape(3, 4), width, height, source=str(path))


def write_projection_txt(camera: Camera, path: str | Path) -> Path:
    """Write ``camera.P`` as three rows of four numbers (exact round trip: 17 significant digits).

    Distortion and image size are not representable and are dropped.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = [" ".join(f"{v:.17g}" for v in row) for row in camera.P]
    path.write_text("\n".join(rows) + "\n")
    return path
