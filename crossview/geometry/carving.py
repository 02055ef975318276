"""Voxel carving: the slow, obvious reference for the shape transfer (tests and benchmarks only).

Fill the ROI with voxels, give each the product over sources of the source beliefs at its
center's projections (soft carving; on {0, 1} masks, binary carving), then render the grid into
the target: a pixel takes the max over the voxels whose projected footprint covers its center.
On binary masks this is the visual hull of Eq. sfs; on soft maps it approximates Eq. maxpool.
The same rules as :func:`crossview.geometry.shape_transfer` hold: a voxel whose center
projects outside a source's map (or behind it) is not carved by that source, and maps are read
with the same conservative interpolation (:func:`crossview.geometry.transfer.sample_maps`).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from crossview.geometry.camera import Camera
from crossview.geometry.transfer import (DEFAULT_MAX_MEMORY_BYTES, MIN_DEPTH, dehomogenize, projection_tensors,
                                         roi_bounds, sample_maps)


def voxel_centers(roi, resolution, dtype=torch.float64, device=None) -> tuple[Tensor, np.ndarray]:
    """(Rx*Ry*Rz, 3) voxel centers (x slowest) and the voxel size (3,) of an ROI grid."""
    lo, hi = roi_bounds(roi)
    res = np.broadcast_to(np.asarray(resolution, dtype=np.int64), (3,))
    if np.any(res < 1):
        raise ValueError(f"resolution: expected positive voxel counts, got {resolution!r}")
    size = (hi - lo) / res
    axes = [torch.as_tensor(lo[k] + (np.arange(res[k]) + 0.5) * size[k], dtype=dtype, device=device)
            for k in range(3)]
    grid = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1)
    return grid.reshape(-1, 3), size


def matched_resolution(cameras: Sequence[Camera], roi, footprint_px: float = 1.0) -> tuple[int, int, int]:
    """Voxel counts per axis such that a voxel's edge spans at most ``footprint_px`` pixels in
    every camera, wherever it sits in the ROI (bound: focal length / nearest ROI depth)."""
    lo, hi = roi_bounds(roi)
    edge = np.inf
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    for cam in cameras:
        # Depth is linear, so its minimum over the box is at a corner.
        nearest = float((corners @ cam.R.T + cam.t)[:, 2].min())
        if nearest <= 0:
            raise ValueError(f"cameras: {cam.name!r} sees part of the ROI at depth <= 0; no finite "
                             "voxel size keeps its footprint bounded")
        edge = min(edge, footprint_px * nearest / max(cam.K[0, 0], cam.K[1, 1]))
    return tuple(int(np.ceil((hi[k] - lo[k]) / edge)) for k in range(3))


def voxel_carve(sources: Sequence[Camera], source_probs: Tensor, roi, resolution) -> Tensor:
    """Occupancy (..., Rx, Ry, Rz): product over sources of beliefs at each voxel center.

    source_probs: (..., n, H, W), each map in its source's pixel grid. Differentiable.
    """
    n = len(sources)
    if source_probs.ndim < 3 or source_probs.shape[-3] != n:
        raise ValueError(f"source_probs: expected shape (..., n={n}, H, W), got {tuple(source_probs.shape)}")
    lead, (H, W) = source_probs.shape[:-3], source_probs.shape[-2:]
    probs = source_probs.reshape(-1, n, H, W)
    centers, _ = voxel_centers(roi, resolution, probs.dtype, probs.device)
    centers_h = torch.cat([centers, centers.new_ones(centers.shape[0], 1)], 1)
    occupancy = None
    for i, cam in enumerate(sources):
        if (cam.height, cam.width) != (H, W):
            raise ValueError(f"source_probs: maps are {W}x{H} but sources[{i}] is {cam.width}x{cam.height}")
        uv = dehomogenize(centers_h @ projection_tensors(cam, probs.dtype, probs.device).T)
        values = sample_maps(probs[:, i], uv)
        occupancy = values if occupancy is None else occupancy * values
    res = np.broadcast_to(np.asarray(resolution, dtype=np.int64), (3,))
    return occupancy.reshape(*lead, *res.tolist())


def render_occupancy(grid: Tensor, roi, target: Camera,
                     max_memory_bytes: int = DEFAULT_MAX_MEMORY_BYTES) -> Tensor:
    """Render occupancy (..., Rx, Ry, Rz) into the target: (..., H_t, W_t).

    Each voxel is splatted conservatively onto every pixel center inside the bounding box of
    its 8 projected corners (which contains its true footprint); a pixel takes the max over
    its voxels (``scatter_reduce`` amax, differentiable), 0 where none lands. Voxels with a
    corner behind the target are skipped.
    """
    lead, res = grid.shape[:-3], grid.shape[-3:]
    occ = grid.reshape(-1, int(np.prod(res)))
    B = occ.shape[0]
    dtype, device = grid.dtype, grid.device
    centers, size = voxel_centers(roi, tuple(res), dtype, device)
    offsets = torch.as_tensor([[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (-0.5, 0.5)],
                              dtype=dtype, device=device) * torch.as_tensor(size, dtype=dtype, device=device)
    P = projection_tensors(target, dtype, device)
    Ht, Wt = target.height, target.width
    out = occ.new_zeros(B, Ht * Wt)
    K_inv_world = torch.as_tensor(target.R.T @ np.linalg.inv(target.K), dtype=dtype, device=device)
    center = torch.as_tensor(target.center, dtype=dtype, device=device)
    half = torch.as_tensor(size / 2, dtype=dtype, device=device)
    chunk = max(1, int(max_memory_bytes // (8 * 3 * 8 * 4 + 16 * B * 8)))
    for start in range(0, centers.shape[0], chunk):
        c = centers[start:start + chunk]
        corners = c[:, None, :] + offsets  # (V, 8, 3)
        hom = torch.cat([corners, corners.new_ones(*corners.shape[:2], 1)], -1) @ P.T
        front = (hom[..., 2] > MIN_DEPTH).all(dim=1)
        uv = dehomogenize(hom)
        u0 = torch.ceil(uv[..., 0].amin(1)).clamp(0, Wt)
        u1 = torch.floor(uv[..., 0].amax(1)).clamp(-1, Wt - 1)
        v0 = torch.ceil(uv[..., 1].amin(1)).clamp(0, Ht)
        v1 = torch.floor(uv[..., 1].amax(1)).clamp(-1, Ht - 1)
        ok = front & (u1 >= u0) & (v1 >= v0)
        span = int(torch.maximum(u1 - u0, v1 - v0)[ok].max().item()) + 1 if ok.any() else 0
        values = occ[:, start:start + chunk]
        for du in range(span):
            for dv in range(span):
                u, v = u0 + du, v0 + dv
                hit = ok & (u <= u1) & (v <= v1)
                # The bounding box is loose (a cube projects to a hexagon): keep the pixels whose
                # ray really passes through the voxel, so the render is the voxel hull's exact
                # silhouette at pixel centers.
                hit &= ray_meets_box(K_inv_world, center, u, v, c - half, c + half)
                if not hit.any():
                    continue
                index = (v[hit] * Wt + u[hit]).long()
                out = out.scatter_reduce(1, index.expand(B, -1), values[:, hit], reduce="amax", include_self=True)
    return out.reshape(*lead, Ht, Wt)


def ray_meets_box(K_inv_world: Tensor, center: Tensor, u: Tensor, v: Tensor, lo: Tensor, hi: Tensor) -> Tensor:
    """(V,) whether the ray through pixel (u, v) meets the box [lo, hi] (V, 3) in front."""
    d = torch.stack([u, v, torch.ones_like(u)], -1) @ K_inv_world.T
    with torch.no_grad():
        t0, t1 = (lo - center) / d, (hi - center) / d
        near = torch.minimum(t0, t1).nan_to_num(nan=-torch.inf).amax(-1)
        far = torch.maximum(t0, t1).nan_to_num(nan=torch.inf).amin(-1)
    return (far >= near) & (far > 0)
