"""What the shape transfer and its voxel-carving reference share: the ROI's bounds, the target's
rays and their interval in the ROI, projections, and how a source map is read at a point.

Both follow the same rules (docs/architecture.md): a point that projects outside a source's map, or behind
the source, is not carved by it (:func:`sample_maps` gives 1), and maps are read conservatively
(the largest of the four pixel centers around the point). Keeping these here, below both, lets
:mod:`crossview.geometry.carving` check the transfer without importing the transfer's search.
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from crossview.geometry.camera import Camera
from crossview.geometry.rig import ROI

# Cap on the working memory of a search along rays (the transfer) or of a rendering (carving);
# both chunk their work to stay under it.
DEFAULT_MAX_MEMORY_BYTES = 256 * 2**20
# A point closer than this to a source's image plane (camera-frame z) counts as behind it.
MIN_DEPTH = 1e-9


def roi_bounds(roi) -> tuple[np.ndarray, np.ndarray]:
    """``(min_xyz, max_xyz)`` float64 arrays from an :class:`ROI` or a pair; ValueError names ``roi``."""
    if isinstance(roi, ROI):
        return roi.min, roi.max
    try:
        lo, hi = roi
        lo = np.asarray(lo.detach().cpu() if isinstance(lo, Tensor) else lo, dtype=np.float64).reshape(-1)
        hi = np.asarray(hi.detach().cpu() if isinstance(hi, Tensor) else hi, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"roi: expected (min_xyz, max_xyz) or ROI ({exc})") from None
    if lo.shape != (3,) or hi.shape != (3,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise ValueError(f"roi: min and max must be finite 3-vectors, got {lo.tolist()} and {hi.tolist()}")
    if np.any(hi <= lo):
        raise ValueError(f"roi: max must exceed min on every axis, got {lo.tolist()} .. {hi.tolist()}")
    return lo, hi


def sample_maps(maps: Tensor, uv: Tensor, mode: str = "conservative") -> Tensor:
    """Sample source maps at pixel positions, with the no-evidence rule.

    maps: (B, H, W) one source's maps for B batch items.
    uv: (P, 2) positions shared by the batch, or (B, P, 2) per batch item; pixel centers at
        integers. Positions with NaN (behind the camera) or outside ``[-0.5, W-0.5] x
        [-0.5, H-0.5]`` give 1 (not carved).
    mode: ``"conservative"`` (what the transfer uses): the largest value among the 2x2 pixel
        centers around the point, i.e. a point is foreground if it lies in a pixel cell with a
        foreground corner. A binary mask is the continuous silhouette sampled at pixel centers,
        so every silhouette point keeps belief 1 unless the silhouette is thinner than a pixel
        there; bilinear sampling gives < 0.5 to points just inside the silhouette's edge and
        breaks the upper bound (measured in docs/transfer.md). ``"bilinear"``: plain
        bilinear interpolation, kept for that comparison.
    Returns (B, P). Differentiable w.r.t. ``maps`` (piecewise linear).
    """
    B, H, W = maps.shape
    size = uv.new_tensor([W, H])
    inside = ((uv >= -0.5) & (uv <= size - 0.5)).all(dim=-1)  # NaN compares False: behind
    uv = torch.where(inside[..., None], uv, torch.zeros_like(uv))
    if mode == "bilinear":
        # align_corners=False puts -1 at u = -0.5 (left edge of pixel 0), so x = (2u + 1)/W - 1
        # lands pixel centers exactly at integers and also works for W = 1.
        grid = (2 * uv + 1) / size - 1
        if uv.ndim == 2:  # one grid for all batch items: batch as channels
            values = F.grid_sample(maps[None], grid[None, :, None, :], mode="bilinear",
                                   padding_mode="border", align_corners=False)[0, :, :, 0]
        else:
            values = F.grid_sample(maps[:, None], grid[:, :, None, :], mode="bilinear",
                                   padding_mode="border", align_corners=False)[:, 0, :, 0]
    elif mode == "conservative":
        u0 = torch.floor(uv[..., 0]).long()
        v0 = torch.floor(uv[..., 1]).long()
        flat = maps.reshape(B, H * W)
        values = None
        for du in (0, 1):
            for dv in (0, 1):
                index = (v0 + dv).clamp(0, H - 1) * W + (u0 + du).clamp(0, W - 1)
                corner = flat[:, index] if uv.ndim == 2 else torch.gather(flat, 1, index)
                values = corner if values is None else torch.maximum(values, corner)
    else:
        raise ValueError(f"mode: expected 'conservative' or 'bilinear', got {mode!r}")
    if inside.ndim == 1:
        inside = inside.expand(B, -1)
    return torch.where(inside, values, torch.ones_like(values))


def target_rays(target: Camera, dtype, device) -> tuple[Tensor, Tensor]:
    """Target camera center (3,) and per-pixel ray directions (H_t*W_t, 3), row-major.

    Directions are scaled so that the ray parameter is the target's camera-frame depth:
    ``X(s) = C + s d`` has depth ``s`` in the target.
    """
    uv1 = np.concatenate([target.pixel_grid().reshape(-1, 2), np.ones((target.height * target.width, 1))], 1)
    dirs = uv1 @ np.linalg.inv(target.K).T @ target.R  # (K^-1 x) rotated to world: R^T K^-1 x
    return (torch.as_tensor(target.center, dtype=dtype, device=device),
            torch.as_tensor(dirs, dtype=dtype, device=device))


def ray_box_interval(origin: Tensor, dirs: Tensor, lo: np.ndarray, hi: np.ndarray) -> tuple[Tensor, Tensor]:
    """Slab test: the parameter interval ``[near, far]`` of ``origin + s dirs`` inside the box, s >= 0.

    origin (3,), dirs (P, 3). Returns near, far (P,); ``near > far`` where the ray misses.
    """
    lo_t, hi_t = dirs.new_tensor(lo), dirs.new_tensor(hi)
    with np.errstate(divide="ignore"):
        inv = 1.0 / dirs  # +-inf on axis-parallel rays: the slab then bounds nothing or everything
    t0 = (lo_t - origin) * inv
    t1 = (hi_t - origin) * inv
    tmin = torch.minimum(t0, t1).nan_to_num(nan=-math.inf)
    tmax = torch.maximum(t0, t1).nan_to_num(nan=math.inf)
    near = tmin.amax(dim=-1).clamp_min(0.0)
    far = tmax.amin(dim=-1)
    return near, far


def projection_tensors(cam: Camera, dtype, device) -> Tensor:
    """3x4 projection matrix of ``cam`` as a tensor."""
    return torch.as_tensor(cam.P, dtype=dtype, device=device)


def dehomogenize(x: Tensor) -> Tensor:
    """(..., 3) homogeneous pixels -> (..., 2); NaN where the depth is <= MIN_DEPTH (behind)."""
    z = x[..., 2:]
    safe = torch.where(z > MIN_DEPTH, z, torch.ones_like(z))
    uv = x[..., :2] / safe
    return torch.where(z > MIN_DEPTH, uv, torch.full_like(uv, math.nan))
