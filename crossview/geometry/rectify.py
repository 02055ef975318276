"""Stereo rectification of a (target, source) camera pair and homography warps of maps.

Rectification turns the epipolar lines of a pair into image rows, so that the supremum over a
target pixel's ray (paper Eq. maxpool) becomes a max along one row of the source's rectified
probability map (paper Sec. 3.3, Eq. maxpool1). Paper Appendix A composes the warp of a network
output as

    ^hbar H_h = (^cbar H_bbar) H_r (^c H_b)^{-1}

(crop -> original image -> rectified image -> rectified crop). Here cameras already carry their
crop in ``K`` (:meth:`Camera.cropped`), so the whole composition is the single homography
``H = K_rect R_rect R^T K^{-1}`` of :func:`rectify_pair`; a rectified crop is just
``rect.target_rect.cropped(box, size)``.

Conventions (docs/architecture.md): ``x ~ K (R X + t)``, pixel centers at integer coordinates, origin
top-left, camera +x right, +y down, +z forward.

Rectified frame: its x axis is the baseline direction, from the target's center to the
source's, so the source always sits on the +x side. A point at rectified depth ``Z > 0`` then
has the same row ``v`` in both rectified cameras and the disparity

    d = u_target - u_source = f_rect * baseline / Z  > 0,

positive for every point in front of the pair. When the source is to the target's left the
rectified images are therefore rotated by about 180 degrees with respect to the originals; the
homographies carry that, callers never need to special-case it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from crossview.geometry.camera import Camera

# Below this sine of the angle between baseline and viewing direction, the rectified frame is
# undefined (the epipole is the image center and no rotation makes the epipolar lines parallel).
DEGENERATE_SINE = 1e-6
# A pixel whose rectified homogeneous depth falls below this (relative) value lies on or beyond
# the line that rectification sends to infinity: the image cannot be mapped into a finite one.
MIN_RECTIFIED_DEPTH = 1e-6


@dataclass(frozen=True, eq=False)
class Rectification:
    """A rectified (target, source) pair; see the module docstring for conventions.

    R_rect: (3, 3) world-to-rectified rotation, rows = rectified x (baseline), y, z axes.
    K_rect: (3, 3) common rectified intrinsics (square pixels, ``fx == fy``).
    target_H, source_H: (3, 3) homographies, original pixels -> rectified pixels,
        ``H = K_rect R_rect R^T K^{-1}`` (paper Appendix A, ``H_r``).
    target_rect, source_rect: the rectified cameras (``K_rect``, ``R_rect``, centers unchanged).
    baseline: distance between the two centers (world units).
    """

    R_rect: np.ndarray
    K_rect: np.ndarray
    target_H: np.ndarray
    source_H: np.ndarray
    target_rect: Camera
    source_rect: Camera
    baseline: float

    @property
    def target_size(self) -> tuple[int, int]:
        """(width, height) of the rectified target image."""
        return self.target_rect.size

    @property
    def source_size(self) -> tuple[int, int]:
        """(width, height) of the rectified source image."""
        return self.source_rect.size

    def disparity(self, depth):
        """Disparity ``u_target - u_source = f B / Z`` at rectified depth ``Z`` (numpy or torch)."""
        return self.K_rect[0, 0] * self.baseline / depth


def rectifying_rotation(target: Camera, source: Camera) -> np.ndarray:
    """(3, 3) world-to-rectified rotation for the pair (``R_1`` of paper Sec. 3.3).

    x: unit baseline, target center -> source center.
    y: ``z_target x x``, normalised: perpendicular to the baseline and to the target's viewing
       direction, so the rectified view turns as little as possible away from the target's.
    z: ``x x y``, the target's viewing direction made perpendicular to the baseline.
    Raises ValueError when the centers coincide or the baseline is parallel to the target's
    viewing direction (forward motion: the epipole is the image center, nothing to rectify).
    """
    offset = source.center - target.center
    baseline = float(np.linalg.norm(offset))
    scale = max(float(np.linalg.norm(target.center)), float(np.linalg.norm(source.center)), 1.0)
    if baseline <= 1e-12 * scale:
        raise ValueError(f"cannot rectify cameras {target.name!r} and {source.name!r}: "
                         f"their centers coincide (baseline {baseline:.3g})")
    x_axis = offset / baseline
    viewing = target.R[2]  # target's +z axis in world coordinates
    y_axis = np.cross(viewing, x_axis)
    sine = float(np.linalg.norm(y_axis))
    if sine < DEGENERATE_SINE:
        raise ValueError(f"cannot rectify cameras {target.name!r} and {source.name!r}: the baseline "
                         f"is parallel to {target.name!r}'s viewing direction (sin = {sine:.3g}); "
                         "the epipole is the image center")
    y_axis = y_axis / sine
    z_axis = np.cross(x_axis, y_axis)
    return np.stack([x_axis, y_axis, z_axis])


def _image_corners(camera: Camera) -> np.ndarray:
    """(4, 2) outer corners of the image (pixel edges: pixel i spans [i - 0.5, i + 0.5])."""
    w, h = camera.width - 0.5, camera.height - 0.5
    return np.array([[-0.5, -0.5], [w, -0.5], [w, h], [-0.5, h]])


def _rectified_normalized(camera: Camera, R_rect: np.ndarray, what: str) -> np.ndarray:
    """(4, 2) normalised rectified coordinates of the camera's image corners.

    Rectified homogeneous depth is linear in pixel coordinates, so positive at the four
    corners means positive over the whole image: the image maps to a finite convex quad.
    """
    corners = np.concatenate([_image_corners(camera), np.ones((4, 1))], axis=1)
    rays = corners @ (R_rect @ camera.R.T @ np.linalg.inv(camera.K)).T
    depth = rays[:, 2] / np.linalg.norm(rays, axis=1)
    if np.any(depth < MIN_RECTIFIED_DEPTH):
        raise ValueError(f"cannot rectify {what} camera {camera.name!r}: part of its image lies "
                         "beyond the rectified horizon (the epipole is inside or too close to the "
                         "image); use a pair with a wider angle between baseline and view")
    return rays[:, :2] / rays[:, 2:]


def rectify_pair(target: Camera, source: Camera, *, size: tuple[int, int] | None = None,
                 fit_source: bool = False) -> Rectification:
    """Rectify ``target`` with respect to ``source`` (paper Sec. 3.3 and Appendix A).

    target, source: pinhole cameras (possibly cropped: their K includes the crop).
    size: (width, height) of both rectified images; default the target's size.
    fit_source: also fit the source's whole image into the rectified frame (at the cost of a
        smaller scale for the target); by default only the target is guaranteed uncut, and
        parts of the source image that fall outside the rectified source image are lost.

    The common ``K_rect`` has square pixels; its focal length is the largest for which the
    fitted image(s) lie inside ``[-0.5, w - 0.5] x [-0.5, h - 0.5]`` and its principal point
    centers them. Both rectified cameras share ``K_rect`` and ``R_rect`` and keep their own
    centers, so every 3D point lands on the same row in both.

    Returns a :class:`Rectification`. Raises ValueError for degenerate pairs (see
    :func:`rectifying_rotation`) and when an image to fit reaches the rectified horizon.
    """
    for role, camera in (("target", target), ("source", source)):
        if not isinstance(camera, Camera):
            raise ValueError(f"{role} must be a Camera, got {type(camera).__name__}")
        if not camera.is_pinhole:
            raise ValueError(f"{role} camera {camera.name!r} has distortion; undistort it first "
                             "(rectification is pinhole geometry)")
    out_w, out_h = (target.width, target.height) if size is None else size
    if isinstance(out_w, bool) or int(out_w) != out_w or int(out_h) != out_h or out_w < 1 or out_h < 1:
        raise ValueError(f"size must be two positive integers (width, height), got {size!r}")
    out_w, out_h = int(out_w), int(out_h)

    R_rect = rectifying_rotation(target, source)
    extent = _rectified_normalized(target, R_rect, "target")
    if fit_source:
        extent = np.concatenate([extent, _rectified_normalized(source, R_rect, "source")])
    lo, hi = extent.min(axis=0), extent.max(axis=0)
    # The image spans out_w pixel widths, from edge -0.5 to edge out_w - 0.5.
    focal = min(out_w / (hi[0] - lo[0]), out_h / (hi[1] - lo[1]))
    center = np.array([(out_w - 1) / 2, (out_h - 1) / 2]) - focal * (lo + hi) / 2
    K_rect = np.array([[focal, 0.0, center[0]], [0.0, focal, center[1]], [0.0, 0.0, 1.0]])

    def rectified(camera: Camera) -> Camera:
        # Same center: t = -R_rect c.
        return Camera(name=f"{camera.name}_rect", K=K_rect, R=R_rect, t=-R_rect @ camera.center,
                      width=out_w, height=out_h)

    def homography(camera: Camera) -> np.ndarray:
        return K_rect @ R_rect @ camera.R.T @ np.linalg.inv(camera.K)

    return Rectification(R_rect=R_rect, K_rect=K_rect, target_H=homography(target),
                         source_H=homography(source), target_rect=rectified(target),
                         source_rect=rectified(source),
                         baseline=float(np.linalg.norm(source.center - target.center)))


def warp_map(prob: torch.Tensor, H, out_size: tuple[int, int], fill: float = 0.0) -> torch.Tensor:
    """Warp maps by a homography (paper Appendix A: ``P -> Pbar`` under ``^hbar H_h``).

    prob: (..., H, W) float32/float64 maps, any device; leading dims are batch.
    H: (3, 3) homography, INPUT pixels -> OUTPUT pixels (numpy or torch), shared by the batch;
        or (..., 3, 3) with the same leading dims as ``prob``, one per map.
    out_size: (w, h) of the output.
    fill: value of output pixels whose preimage falls outside the input image (outside its
        pixel edges ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``) or behind the input's horizon.
    Returns (..., h, w), same dtype and device, differentiable w.r.t. ``prob``.

    Backward mapping: each output pixel center is sent through ``H^{-1}`` and the input is
    sampled bilinearly there (``grid_sample``, ``align_corners=True`` so that normalised -1/+1
    are the centers of the first/last pixels, matching integer pixel centers). Within the half
    pixel between the outermost centers and the image edge the border value is held.
    """
    if not isinstance(prob, torch.Tensor) or prob.ndim < 2:
        raise ValueError(f"prob must be a tensor (..., H, W), got "
                         f"{type(prob).__name__} {getattr(prob, 'shape', '')}")
    if prob.dtype not in (torch.float32, torch.float64):
        raise ValueError(f"prob must be float32 or float64, got {prob.dtype}")
    try:
        out_w, out_h = (int(v) for v in out_size)
    except (TypeError, ValueError):
        raise ValueError(f"out_size must be (width, height), got {out_size!r}") from None
    if out_w < 1 or out_h < 1:
        raise ValueError(f"out_size must be positive, got {out_size!r}")
    lead, (in_h, in_w) = prob.shape[:-2], prob.shape[-2:]
    H = torch.as_tensor(H, dtype=torch.float64, device=prob.device)
    if H.shape != (3, 3) and H.shape != lead + (3, 3):
        raise ValueError(f"H must be (3, 3) or {tuple(lead) + (3, 3)} for prob {tuple(prob.shape)}, "
                         f"got {tuple(H.shape)}")
    if not torch.isfinite(H).all():
        raise ValueError("H contains NaN or infinite values")
    per_map = H.ndim > 2
    # Invert in float64 whatever the maps' dtype: homographies are often badly scaled.
    H_inv = torch.linalg.inv(H.reshape(-1, 3, 3))  # (B or 1, 3, 3)

    v, u = torch.meshgrid(torch.arange(out_h, dtype=torch.float64, device=prob.device),
                          torch.arange(out_w, dtype=torch.float64, device=prob.device), indexing="ij")
    pixels = torch.stack([u, v, torch.ones_like(u)], dim=-1).reshape(-1, 3)  # (h*w, 3)
    pre = pixels @ H_inv.transpose(-1, -2)  # (B, h*w, 3)
    # The sign of a homography is arbitrary; the valid side of the horizon is the side the
    # input's own pixels lie on, i.e. the sign of w at the input's center.
    in_center = torch.tensor([(in_w - 1) / 2, (in_h - 1) / 2, 1.0], dtype=torch.float64, device=prob.device)
    side = torch.sign((H.reshape(-1, 3, 3) @ in_center)[:, 2])  # (B,)
    w_h = pre[..., 2] * side[:, None]
    in_front = w_h > 1e-12
    safe_w = torch.where(in_front, pre[..., 2], torch.ones_like(w_h))
    x, y = pre[..., 0] / safe_w, pre[..., 1] / safe_w
    inside = in_front & (x >= -0.5) & (x <= in_w - 0.5) & (y >= -0.5) & (y <= in_h - 0.5)
    # Normalise to [-1, 1] between the first and last pixel centers; a single row/column has
    # only one center, and border padding makes any coordinate sample it.
    gx = 2 * x / (in_w - 1) - 1 if in_w > 1 else torch.zeros_like(x)
    gy = 2 * y / (in_h - 1) - 1 if in_h > 1 else torch.zeros_like(y)
    grid = torch.stack([gx, gy], dim=-1).where(inside[..., None], torch.zeros(()).to(gx))
    grid = grid.reshape(-1, out_h, out_w, 2).to(prob.dtype)
    inside = inside.reshape(-1, 1, out_h, out_w)

    if per_map:
        maps = prob.reshape(-1, 1, in_h, in_w)  # (B, 1, H, W), one homography each
    else:
        maps = prob.reshape(1, -1, in_h, in_w)  # (1, B, H, W), one homography for all
    sampled = F.grid_sample(maps, grid, mode="bilinear", padding_mode="border", align_corners=True)
    out = torch.where(inside, sampled, torch.full((), fill, dtype=prob.dtype, device=prob.device))
    return out.reshape(lead + (out_h, out_w))
