"""Pinhole cameras with OpenCV distortion, world-to-camera extrinsics and crops.

Convention (docs/architecture.md): ``x ~ K (R X + t)``, pixel centers at integer coordinates, origin at the
top-left pixel's center. ``R`` and ``t`` map world points into the camera frame, whose +z axis
looks forward, +x right, +y down (OpenCV).

All geometry that the transfer uses is pinhole: images and masks are undistorted once, at
import (:meth:`Camera.undistort_image`), after which the camera's ``dist`` is empty.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import sys

import numpy as np

from crossview.errors import CalibrationError
from crossview.names import name_problem, NAME_RULE, shown

# Distortion models that OpenCV understands, by coefficient count (k1 k2 p1 p2 [k3 [k4 k5 k6
# [s1 s2 s3 s4 [tx ty]]]]). Any other count is an unknown model.
OPENCV_DIST_LENGTHS = (0, 4, 5, 8, 12, 14)
ROTATION_TOLERANCE = 1e-6
MAX_SIDE = 2**31 - 1  # an image's width or height: the store's integer columns (docs/security/bounds.md)


def _as_matrix(value, shape: tuple[int, ...], camera: str, name: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:  # OverflowError: an int past a float's range
        raise CalibrationError(camera, name, f"not numeric ({exc})") from None
    if array.shape != shape:
        # Accept a flat list of the right size (many formats store matrices row-major flat).
        if array.size == int(np.prod(shape)) and array.ndim <= 1:
            array = array.reshape(shape)
        else:
            raise CalibrationError(camera, name, f"expected shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise CalibrationError(camera, name, "contains NaN or infinite values")
    return array


def check_rotation(R: np.ndarray, camera: str, name: str = "R") -> None:
    """Raise CalibrationError unless ``R`` is orthonormal with det +1 within 1e-6."""
    error = np.abs(R @ R.T - np.eye(3)).max()
    if error > ROTATION_TOLERANCE:
        raise CalibrationError(camera, name, f"not a rotation: |R R^T - I| = {error:.3g} > 1e-6")
    det = np.linalg.det(R)
    if abs(det - 1.0) > ROTATION_TOLERANCE:
        raise CalibrationError(camera, name, f"not a rotation: det(R) = {det:.6g}, expected +1")


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated view. Arrays are float64 numpy; see the module docstring for conventions.

    Construction validates every field and raises :class:`CalibrationError` naming the camera
    and the field: the name must be a name (:mod:`crossview.names`: it becomes a folder of the rig
    folder), K 3x3 upper-triangular-ish with positive focal lengths, R a rotation, t a 3-vector,
    dist an OpenCV coefficient vector, width and height positive integers.
    """

    name: str
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        name = self.name
        problem = name_problem(name)
        if problem is not None:
            raise CalibrationError(shown(name) if isinstance(name, str) else str(name), "name",
                                   f"not a name ({problem}); {NAME_RULE}")
        K = _as_matrix(self.K, (3, 3), name, "K")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CalibrationError(name, "K", f"non-positive focal length (fx={K[0, 0]:g}, fy={K[1, 1]:g})")
        if abs(K[2, 2]) < 1e-12 or np.abs(K[2, :2]).max() > 1e-9 or abs(K[1, 0]) > 1e-9:
            raise CalibrationError(name, "K", "last row must be [0, 0, k33 != 0] and K[1,0] = 0")
        K = K / K[2, 2]
        R = _as_matrix(self.R, (3, 3), name, "R")
        check_rotation(R, name)
        t = _as_matrix(self.t, (3,), name, "t")
        try:
            dist = np.asarray(self.dist if self.dist is not None else [], dtype=np.float64).reshape(-1)
        except (TypeError, ValueError, OverflowError) as exc:
            raise CalibrationError(name, "dist", f"not numeric ({exc})") from None
        if dist.size not in OPENCV_DIST_LENGTHS:
            raise CalibrationError(
                name, "dist", f"unknown distortion model: {dist.size} coefficients "
                f"(OpenCV models take {', '.join(map(str, OPENCV_DIST_LENGTHS[1:]))})")
        if not np.all(np.isfinite(dist)):
            raise CalibrationError(name, "dist", "contains NaN or infinite values")
        for axis in ("width", "height"):
            value = getattr(self, axis)
            # Compared before float(): float() of an int past a float's range raises OverflowError.
            if isinstance(value, bool) or not isinstance(value, (int, np.integer, float)) or not 0 < value <= MAX_SIDE \
                    or not float(value).is_integer():
                shown_value = (f"a {value.bit_length()}-bit integer" if isinstance(value, int) and
                               value.bit_length() > 256 else repr(value))
                raise CalibrationError(name, axis, f"image size must be a positive integer up to {MAX_SIDE}, got "
                                                   f"{shown_value}")
            object.__setattr__(self, axis, int(value))
        if np.all(dist == 0):
            dist = np.zeros(0)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "dist", dist)

    # ----------------------------------------------------------------- derived quantities
    @property
    def P(self) -> np.ndarray:
        """3x4 projection matrix ``K [R | t]``."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    @property
    def center(self) -> np.ndarray:
        """Camera center in world coordinates, ``-R^T t``."""
        return -self.R.T @ self.t

    @property
    def size(self) -> tuple[int, int]:
        return self.width, self.height

    @property
    def is_pinhole(self) -> bool:
        return self.dist.size == 0

    def replace(self, **changes) -> "Camera":
        return replace(self, **changes)

    # ----------------------------------------------------------------- projection
    def project(self, points, *, distort: bool = False):
        """Project world points.

        points: (..., 3) world coordinates, numpy or torch.
        Returns ``(uv, depth)``: uv (..., 2) pixel coordinates and depth (...) the camera-frame z
        (negative behind the camera; uv is then meaningless). ``distort=True`` applies the
        camera's distortion (numpy only; the transfer never needs it).
        """
        # torch only when the caller has it loaded: the server's manifest checks cameras without it.
        torch = sys.modules.get("torch")
        if torch is not None and isinstance(points, torch.Tensor):
            R = torch.as_tensor(self.R, dtype=points.dtype, device=points.device)
            t = torch.as_tensor(self.t, dtype=points.dtype, device=points.device)
            K = torch.as_tensor(self.K, dtype=points.dtype, device=points.device)
            cam = points @ R.T + t
            depth = cam[..., 2]
            safe = torch.where(depth.abs() < 1e-12, torch.full_like(depth, 1e-12), depth)
            xy = cam[..., :2] / safe[..., None]
            uv = xy @ K[:2, :2].T + K[:2, 2]
            return uv, depth
        points = np.asarray(points, dtype=np.float64)
        cam = points @ self.R.T + self.t
        depth = cam[..., 2]
        safe = np.where(np.abs(depth) < 1e-12, 1e-12, depth)
        xy = cam[..., :2] / safe[..., None]
        if distort and not self.is_pinhole:
            xy = _distort_normalized(xy, self.dist)
        uv = xy @ self.K[:2, :2].T + self.K[:2, 2]
        return uv, depth

    def unproject(self, uv, depth):
        """World points at camera-frame depth ``depth`` (...) behind pixels ``uv`` (..., 2)."""
        uv = np.asarray(uv, dtype=np.float64)
        depth = np.asarray(depth, dtype=np.float64)
        ones = np.ones(uv.shape[:-1] + (1,))
        xy1 = np.concatenate([uv, ones], axis=-1) @ np.linalg.inv(self.K).T
        cam = xy1 * depth[..., None]
        return (cam - self.t) @ self.R

    def ray(self, uv):
        """Rays through pixels: ``(origin (3,), directions (..., 2)->(..., 3) unit, world)``."""
        uv = np.asarray(uv, dtype=np.float64)
        ones = np.ones(uv.shape[:-1] + (1,))
        d_cam = np.concatenate([uv, ones], axis=-1) @ np.linalg.inv(self.K).T
        d_world = d_cam @ self.R
        return self.center, d_world / np.linalg.norm(d_world, axis=-1, keepdims=True)

    def pixel_grid(self) -> np.ndarray:
        """(H, W, 2) pixel-center coordinates (u, v)."""
        v, u = np.mgrid[0:self.height, 0:self.width].astype(np.float64)
        return np.stack([u, v], axis=-1)

    # ----------------------------------------------------------------- crops
    def cropped(self, box: Sequence[float], size: int | tuple[int, int]) -> "Camera":
        """The camera of the crop ``box`` resized to ``size``.

        box: ``(x0, y0, x1, y1)`` edges in this camera's pixel coordinates (pixel i spans
        [i - 0.5, i + 0.5]); it may extend past the image (the crop is then padded).
        size: output side (square) or ``(width, height)``.
        The result has ``K' = H_crop K`` (paper Appendix A), same R, t and distortion.
        """
        H = crop_homography(box, size)
        out_w, out_h = (size, size) if np.isscalar(size) else size
        return replace(self, name=self.name, K=H @ self.K, width=int(out_w), height=int(out_h))

    # ----------------------------------------------------------------- undistortion
    def undistort_image(self, image: np.ndarray, *, mask: bool = False) -> tuple[np.ndarray, "Camera"]:
        """Undistort ``image`` (H, W[, C]) and return it with the pinhole camera it now has.

        The pinhole camera keeps K (pixels near the principal point do not move). Masks use
        nearest-neighbour interpolation so they stay binary.
        """
        if self.is_pinhole:
            return image, self
        import cv2

        if image.shape[:2] != (self.height, self.width):
            raise CalibrationError(self.name, "width",
                                   f"image is {image.shape[1]}x{image.shape[0]}, calibration says "
                                   f"{self.width}x{self.height}")
        map1, map2 = cv2.initUndistortRectifyMap(self.K, self.dist, None, self.K,
                                                 (self.width, self.height), cv2.CV_32FC1)
        interp = cv2.INTER_NEAREST if mask else cv2.INTER_LINEAR
        out = cv2.remap(image, map1, map2, interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return out, replace(self, dist=np.zeros(0))

    def undistort_mask(self, mask: np.ndarray) -> tuple[np.ndarray, "Camera"]:
        return self.undistort_image(mask, mask=True)

    def undistorted_in_image(self) -> np.ndarray:
        """(H, W) bool: pixels of the undistorted image that some pixel of the original holds.

        Undistortion with the same K moves pixels; where it reads from outside the original
        image (the corners, under pincushion distortion) it pads with 0, which is no evidence
        of background (docs/architecture.md). All True for a pinhole camera.
        """
        if self.is_pinhole:
            return np.ones((self.height, self.width), dtype=bool)
        return self.undistort_mask(np.ones((self.height, self.width), dtype=np.uint8))[0] > 0

    # ----------------------------------------------------------------- serialisation
    def to_dict(self) -> dict:
        return {"name": self.name, "width": self.width, "height": self.height,
                "K": self.K.tolist(), "dist": self.dist.tolist(), "R": self.R.tolist(),
                "t": self.t.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> "Camera":
        name = data.get("name") if isinstance(data, dict) else None
        if not isinstance(data, dict):
            raise CalibrationError(None, "camera", f"expected an object, got {type(data).__name__}")
        for key in ("name", "width", "height", "K", "R", "t"):
            if key not in data:
                raise CalibrationError(name, key, "missing")
        return cls(name=data["name"], K=data["K"], R=data["R"], t=data["t"],
                   width=data["width"], height=data["height"], dist=data.get("dist", []))

    def __repr__(self) -> str:
        f = self.K[0, 0]
        return f"Camera({self.name!r}, {self.width}x{self.height}, f={f:.1f}, center={np.round(self.center, 3).tolist()})"


def crop_homography(box: Sequence[float], size: int | tuple[int, int]) -> np.ndarray:
    """3x3 affine map from original pixels to crop pixels (paper Appendix A, ``^cH_b``).

    With pixel centers at integers, output pixel j's center sits at ``x0 + (j + 0.5) s`` with
    ``s = (x1 - x0) / out_w``; hence ``u' = (u - x0) / s - 0.5``.
    """
    x0, y0, x1, y1 = (float(v) for v in box)
    out_w, out_h = (size, size) if np.isscalar(size) else size
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f"crop box must have positive extent, got {tuple(box)}")
    if out_w <= 0 or out_h <= 0:
        raise ValueError(f"crop size must be positive, got {size}")
    sx, sy = (x1 - x0) / out_w, (y1 - y0) / out_h
    return np.array([[1 / sx, 0, -x0 / sx - 0.5], [0, 1 / sy, -y0 / sy - 0.5], [0, 0, 1]])


def crop_image(image: np.ndarray, box: Sequence[float], size: int | tuple[int, int], *, mask: bool = False) -> np.ndarray:
    """Crop ``box`` out of ``image`` and resize it to ``size`` (zero padding outside the image).

    Uses the same homography as :meth:`Camera.cropped`, so a crop and its camera always agree.
    Images use area-aware linear interpolation; masks nearest neighbour.
    """
    import cv2

    H = crop_homography(box, size)
    out_w, out_h = (size, size) if np.isscalar(size) else size
    interp = cv2.INTER_NEAREST if mask else cv2.INTER_LINEAR
    if not mask:
        # Pre-blur when shrinking a lot so that bilinear sampling does not alias; per axis, as a
        # box cut to the image scales its two axes differently.
        sigmas = [0.5 / scale * 0.5 if scale < 0.5 else 0.0 for scale in (H[0, 0], H[1, 1])]
        if max(sigmas) > 0:
            image = cv2.GaussianBlur(image, (0, 0), sigmaX=sigmas[0] or 1e-3, sigmaY=sigmas[1] or 1e-3)
    return cv2.warpAffine(image, H[:2], (int(out_w), int(out_h)), flags=interp,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Apply OpenCV's radial-tangential model (k1 k2 p1 p2 k3, rational k4-k6 ignored if zero)."""
    coeffs = np.zeros(14)
    coeffs[: dist.size] = dist
    k1, k2, p1, p2, k3, k4, k5, k6 = coeffs[:8]
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + coeffs[8] * r2 + coeffs[9] * r2**2
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + coeffs[10] * r2 + coeffs[11] * r2**2
    return np.stack([xd, yd], axis=-1)
