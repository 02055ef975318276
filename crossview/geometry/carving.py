"""Voxel carving: the slow, obvious reference for the shape transfer (tests and benchmarks only).

Fill the ROI with voxels, give each the product over sources of the source beliefs at its
center's projections (soft carving; on {0, 1} masks, binary carving), then render the grid into
the target: a pixel takes the max over the voxels whose projected footprint covers its center.
On binary masks this is the visual hull of Eq. sfs; on soft maps it approximates Eq. maxpool.
The same rules as :func:`crossview.geometry.shape_transfer` hold: a voxel whose center
projects outside a source's map (or behind it) is not carved by that source, and maps are read
with the same conservative interpolation (:func:`crossview.geometry.sampling.sample_maps`).

Uniform voxels at matched resolution (half a pixel) are about 2% of IoU from the exact answer on
limb-sized silhouettes (docs/transfer.md), so two more tools sit here: :func:`exact_hull`, the
exact pixel-center answer on binary masks (no voxels, no steps), and :func:`octree_carve` /
:func:`render_boxes`, whose proven-inside and covering boxes bracket it independently.
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np
import torch
from torch import Tensor

from crossview.geometry.camera import Camera
from crossview.geometry.sampling import (DEFAULT_MAX_MEMORY_BYTES, MIN_DEPTH, dehomogenize, projection_tensors,
                                         ray_box_interval, roi_bounds, sample_maps, target_rays)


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



def box_pixel_span(corners: torch.Tensor, P: torch.Tensor, width: int, height: int):
    """Pixel centers covered by the projected bounding box of each box's 8 ``corners`` (V, 8, 3).

    Returns ``(u0, u1, v0, v1, ok)``: inclusive integer column and row ranges clipped to the
    image, and ``ok`` (V,) where the box is in front of the camera and covers a pixel center.
    """
    hom = torch.cat([corners, corners.new_ones(*corners.shape[:2], 1)], -1) @ P.T
    front = (hom[..., 2] > MIN_DEPTH).all(dim=1)
    uv = dehomogenize(hom)
    u0 = torch.ceil(uv[..., 0].amin(1)).clamp(0, width)
    u1 = torch.floor(uv[..., 0].amax(1)).clamp(-1, width - 1)
    v0 = torch.ceil(uv[..., 1].amin(1)).clamp(0, height)
    v1 = torch.floor(uv[..., 1].amax(1)).clamp(-1, height - 1)
    return u0, u1, v0, v1, front & (u1 >= u0) & (v1 >= v0)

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
        u0, u1, v0, v1, ok = box_pixel_span(corners, P, Wt, Ht)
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


# ------------------------------------------------------------------------------ octree carving
class CarvedBoxes(NamedTuple):
    """Axis-aligned world boxes from :func:`octree_carve`: lo, hi (N, 3); level (N,) int64, the
    subdivision each box came from (0 = the coarse grid); proven (N,) bool, the box lies wholly
    in the hull; kept (N,) bool, the box belongs to the voxel hull (proven, or undecided at the
    finest level with its center in the hull). Undecided finest boxes whose center is outside
    are listed too (kept False): with them the boxes cover the whole hull."""

    lo: Tensor
    hi: Tensor
    level: Tensor
    proven: Tensor
    kept: Tensor

    def select(self, which: Tensor) -> "CarvedBoxes":
        return CarvedBoxes(*(x[which] for x in self))


def octree_carve(sources: Sequence[Camera], masks: Tensor, roi, resolution, levels: int) -> CarvedBoxes:
    """Binary visual hull (Eq. sfs) as boxes, by octree carving (Szeliski 1993).

    Start from the grid ``resolution`` over the ROI. A box is *full* if in every source each
    pixel cell its projection's bounding box meets reads foreground (conservative reading, as
    :func:`crossview.geometry.sampling.sample_maps`), so the whole box lies in the hull;
    *empty* if in some source every such cell reads background and the box projects inside that
    source's map, so no point of it does; otherwise it is split into 8 and tested again, down
    to ``levels`` splits. A box still undecided at the finest level is kept iff its center is
    in the hull (the rule of :func:`voxel_carve`). Out-of-image and behind-camera points are not
    carved, as in the transfer. So the proven boxes lie inside the hull and all boxes returned
    cover it: rendered, they bracket the hull's exact silhouette (:func:`exact_hull`).

    Why: a uniform grid renders with an error band of about half a voxel all along the
    silhouette, and on limbs a few pixels wide that band alone costs 2% of IoU at half-pixel
    voxels. Here full boxes render exactly and only the finest boundary boxes err, so the band
    shrinks with the finest level at the price of the surface's voxels, not the volume's.

    masks: (n, H, W) binary maps (any dtype; nonzero = foreground), each in its source's grid.
    """
    n = len(sources)
    if masks.ndim != 3 or masks.shape[0] != n:
        raise ValueError(f"masks: expected shape (n={n}, H, W), got {tuple(masks.shape)}")
    if int(levels) < 0:
        raise ValueError(f"levels: expected a count >= 0, got {levels!r}")
    H, W = masks.shape[-2:]
    for i, cam in enumerate(sources):
        if (cam.height, cam.width) != (H, W):
            raise ValueError(f"masks: maps are {W}x{H} but sources[{i}] is {cam.width}x{cam.height}")
    dtype = torch.float64
    fg = masks.to(dtype) > 0.5
    tables = [cell_table(fg[i]) for i in range(n)]
    Ps = [projection_tensors(cam, dtype, masks.device) for cam in sources]
    centers, size = voxel_centers(roi, resolution, dtype, masks.device)
    half = centers.new_tensor(size / 2).expand_as(centers)
    parts = []
    for level in range(int(levels) + 1):
        full = torch.ones(centers.shape[0], dtype=torch.bool, device=centers.device)
        empty = torch.zeros_like(full)
        for P, table in zip(Ps, tables):
            source_full, source_empty = classify_boxes(centers - half, centers + half, P, table, W, H)
            full &= source_full
            empty |= source_empty
        undecided = ~full & ~empty
        listed, kept = full, full
        if level == int(levels):
            inside = torch.ones_like(full)
            for i, P in enumerate(Ps):
                uv = dehomogenize(torch.cat([centers, centers.new_ones(centers.shape[0], 1)], 1) @ P.T)
                inside &= sample_maps(fg[i][None].to(dtype), uv)[0] > 0.5
            listed, kept = full | undecided, full | (undecided & inside)
        parts.append(CarvedBoxes(centers[listed] - half[listed], centers[listed] + half[listed],
                                 torch.full((int(listed.sum()),), level, dtype=torch.int64, device=centers.device),
                                 full[listed], kept[listed]))
        if level < int(levels):
            centers, half = split_boxes(centers[undecided], half[undecided])
    return CarvedBoxes(*(torch.cat(fields) for fields in zip(*parts)))


def cell_table(mask: Tensor) -> Tensor:
    """Summed-area table (H+2, W+2) int64 of a bool mask's foreground *cells*.

    Cell (j, k) holds the points with ``floor(u) = j``, ``floor(v) = k``, j in -1..W-1, k in
    -1..H-1; it reads foreground iff one of its 4 corner pixel centers (clamped to the map)
    does, which is the conservative interpolation. Entry [k + 2, j + 2] counts foreground
    cells with indices <= (j, k); row and column 0 are zero.
    """
    padded = torch.nn.functional.pad(mask[None, None].double(), (1, 1, 1, 1), mode="replicate")[0, 0]
    cells = torch.nn.functional.max_pool2d(padded[None, None], 2, stride=1)[0, 0] > 0.5  # (H+1, W+1)
    table = torch.zeros(cells.shape[0] + 1, cells.shape[1] + 1, dtype=torch.int64, device=mask.device)
    table[1:, 1:] = cells.long().cumsum(0).cumsum(1)
    return table


def classify_boxes(lo: Tensor, hi: Tensor, P: Tensor, table: Tensor, W: int, H: int) -> tuple[Tensor, Tensor]:
    """Per box (lo, hi: (V, 3)), whether one source proves it wholly inside its cone (full) or
    wholly outside (empty), from the bounding box of its 8 projected corners (which contains its
    projection). A box partly behind the source proves nothing; wholly behind, or projecting
    outside the map, it is not carved (full)."""
    offsets = torch.as_tensor([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=lo.dtype,
                              device=lo.device)
    corners = lo[:, None, :] + offsets * (hi - lo)[:, None, :]  # (V, 8, 3)
    hom = torch.cat([corners, corners.new_ones(*corners.shape[:2], 1)], -1) @ P.T
    depth = hom[..., 2]
    front, behind = (depth > MIN_DEPTH).all(1), (depth <= MIN_DEPTH).all(1)
    uv = hom[..., :2] / torch.where(depth > MIN_DEPTH, depth, torch.ones_like(depth))[..., None]
    u0, u1 = uv[..., 0].amin(1), uv[..., 0].amax(1)
    v0, v1 = uv[..., 1].amin(1), uv[..., 1].amax(1)
    within = (u0 >= -0.5) & (u1 <= W - 0.5) & (v0 >= -0.5) & (v1 <= H - 0.5)
    outside = (u1 < -0.5) | (u0 > W - 0.5) | (v1 < -0.5) | (v0 > H - 0.5)
    # Cells met by the part of the bounding box inside the map (the rest is not carved).
    j0 = torch.floor(u0.clamp(-0.5, W - 0.5)).long() + 1
    j1 = torch.floor(u1.clamp(-0.5, W - 0.5)).long() + 1
    k0 = torch.floor(v0.clamp(-0.5, H - 0.5)).long() + 1
    k1 = torch.floor(v1.clamp(-0.5, H - 0.5)).long() + 1
    count = table[k1 + 1, j1 + 1] - table[k0, j1 + 1] - table[k1 + 1, j0] + table[k0, j0]
    cells = (j1 - j0 + 1) * (k1 - k0 + 1)
    full = behind | (front & (outside | (count == cells)))
    empty = front & within & (count == 0)
    return full, empty


def split_boxes(centers: Tensor, half: Tensor) -> tuple[Tensor, Tensor]:
    """The 8 children of each box (centers, half sizes: (V, 3)) -> (8V, 3) each."""
    signs = torch.as_tensor([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)],
                            dtype=centers.dtype, device=centers.device)
    children = centers[:, None, :] + signs * half[:, None, :]
    return children.reshape(-1, 3), (half / 2).repeat_interleave(8, dim=0)


def render_boxes(boxes: CarvedBoxes, target: Camera, max_memory_bytes: int = DEFAULT_MAX_MEMORY_BYTES) -> Tensor:
    """(H_t, W_t) bool: pixels whose center ray meets a kept box in front of the target."""
    Ht, Wt = target.height, target.width
    out = torch.zeros(Ht * Wt, dtype=torch.bool, device=boxes.lo.device)
    P = projection_tensors(target, boxes.lo.dtype, boxes.lo.device)
    K_inv_world = torch.as_tensor(target.R.T @ np.linalg.inv(target.K), dtype=boxes.lo.dtype, device=boxes.lo.device)
    center = torch.as_tensor(target.center, dtype=boxes.lo.dtype, device=boxes.lo.device)
    offsets = torch.as_tensor([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=boxes.lo.dtype,
                              device=boxes.lo.device)
    chunk = max(1, int(max_memory_bytes // (8 * 4 * 8 * 4)))
    # One level at a time, so the pixel loop spans that level's box size, not the largest's.
    for level in torch.unique(boxes.level).tolist():
        lo_all, hi_all = boxes.lo[boxes.level == level], boxes.hi[boxes.level == level]
        for start in range(0, lo_all.shape[0], chunk):
            lo, hi = lo_all[start:start + chunk], hi_all[start:start + chunk]
            corners = lo[:, None, :] + offsets * (hi - lo)[:, None, :]
            u0, u1, v0, v1, ok = box_pixel_span(corners, P, Wt, Ht)
            if not ok.any():
                continue
            lo, hi, u0, u1, v0, v1 = lo[ok], hi[ok], u0[ok], u1[ok], v0[ok], v1[ok]
            span_u, span_v = int((u1 - u0).max()) + 1, int((v1 - v0).max()) + 1
            for du in range(span_u):
                for dv in range(span_v):
                    u, v = u0 + du, v0 + dv
                    hit = (u <= u1) & (v <= v1)
                    hit &= ray_meets_box(K_inv_world, center, u, v, lo, hi)
                    out[(v[hit] * Wt + u[hit]).long()] = True
    return out.reshape(Ht, Wt)


# ------------------------------------------------------------------------------ exact reference
def exact_hull(target: Camera, sources: Sequence[Camera], masks: Tensor, roi, max_points: int = 2**21) -> Tensor:
    """(H_t, W_t) bool: whether each target pixel-center ray meets the conservative visual hull.

    The hull is the set of ROI points whose conservative reading (:func:`sample_maps`) is
    foreground in every source (Eq. sfs with the transfer's rules). A conservative reading is
    constant on each pixel cell ``floor(u), floor(v)``, so along a ray each source's value only
    changes where the ray's projection crosses an integer column or row (or leaves the map):
    split the ray's ROI interval at all those crossings, from all sources, and the product is
    constant on each piece. One point per piece (its middle) decides the ray exactly, with no
    step size. This is the limit both the voxel carving (voxels -> 0) and the transfer
    (steps -> 0) tend to; pieces of zero length (a ray through a cell corner exactly) are
    ignored.

    masks: (n, H, W), nonzero = foreground. Cost: one point per cell crossed per source.
    """
    n = len(sources)
    if masks.ndim != 3 or masks.shape[0] != n:
        raise ValueError(f"masks: expected shape (n={n}, H, W), got {tuple(masks.shape)}")
    H, W = masks.shape[-2:]
    for i, cam in enumerate(sources):
        if (cam.height, cam.width) != (H, W):
            raise ValueError(f"masks: maps are {W}x{H} but sources[{i}] is {cam.width}x{cam.height}")
    dtype, device = torch.float64, masks.device
    fg = (masks.to(dtype) > 0.5).to(dtype)
    lo, hi = roi_bounds(roi)
    origin, dirs = target_rays(target, dtype, device)
    near, far = ray_box_interval(origin, dirs, lo, hi)
    rays = torch.nonzero(far >= near).squeeze(1)
    near, far = near[rays], far[rays]
    origin_h = torch.cat([origin, origin.new_ones(1)])
    dirs_h = torch.cat([dirs[rays], dirs.new_zeros(rays.shape[0], 1)], 1)
    Ps = [projection_tensors(cam, dtype, device) for cam in sources]
    a = [(P @ origin_h).expand(rays.shape[0], 3) for P in Ps]
    b = [dirs_h @ P.T for P in Ps]

    cuts = [near[:, None], far[:, None]]
    for i in range(n):
        # Where the point passes behind source i (depth MIN_DEPTH), and where its projection
        # crosses a cell boundary or a map edge.
        za, zb = a[i][:, 2], b[i][:, 2]
        behind = (MIN_DEPTH - za) / torch.where(zb == 0, torch.ones_like(zb), zb)
        cuts.append(within_interval(torch.where(zb == 0, far, behind)[:, None], near, far))
        for k, size in ((0, W), (1, H)):
            cuts.append(axis_crossings(a[i][:, k], b[i][:, k], za, zb, near, far, size))
    cuts = torch.sort(torch.cat(cuts, 1), dim=1).values  # (R, M), padding at far
    middles = (cuts[:, :-1] + cuts[:, 1:]) / 2
    real = cuts[:, 1:] > cuts[:, :-1]
    hit = torch.zeros(rays.shape[0], dtype=torch.bool, device=device)
    per_chunk = max(1, max_points // max(1, middles.shape[1]))
    for start in range(0, rays.shape[0], per_chunk):
        s = middles[start:start + per_chunk]
        inside = real[start:start + per_chunk].clone()
        for i in range(n):
            hom = a[i][start:start + per_chunk, None, :] + s[..., None] * b[i][start:start + per_chunk, None, :]
            inside &= sample_maps(fg[i][None], dehomogenize(hom).reshape(-1, 2))[0].reshape(s.shape) > 0.5
        hit[start:start + per_chunk] = inside.any(1)
    out = torch.zeros(target.height * target.width, dtype=torch.bool, device=device)
    out[rays] = hit
    return out.reshape(target.height, target.width)


def axis_crossings(xa: Tensor, xb: Tensor, za: Tensor, zb: Tensor, near: Tensor, far: Tensor, size: int) -> Tensor:
    """Ray parameters s in (near, far) where ``x(s) = (xa + s xb) / (za + s zb)`` crosses an
    integer (a cell boundary) or a map edge (-0.5, ``size - 0.5``). All inputs (R,).

    x is monotone in s while the depth ``za + s zb`` is positive, so it crosses exactly the
    integers between its values at near and far (clamped to the map: beyond it the reading is
    constant, not carved). Returns (R, M), padded with far.
    """
    def coord(s):
        z = za + s * zb
        return (xa + s * xb) / torch.where(z > MIN_DEPTH, z, torch.full_like(z, MIN_DEPTH))

    x0, x1 = coord(near), coord(far)
    low = torch.floor(torch.minimum(x0, x1).clamp(-1, size))
    count = (torch.ceil(torch.maximum(x0, x1).clamp(-1, size)) - low).long() + 1
    q = low[:, None] + torch.arange(int(count.max()) if count.numel() else 0, dtype=near.dtype, device=near.device)
    q = torch.cat([q, q.new_tensor([-0.5, size - 0.5]).expand(q.shape[0], 2)], 1)
    # x(s) = q  <=>  xa + s xb = q (za + s zb)
    slope = xb[:, None] - q * zb[:, None]
    s = (q * za[:, None] - xa[:, None]) / torch.where(slope == 0, torch.ones_like(slope), slope)
    return within_interval(torch.where(slope == 0, far[:, None].expand_as(s), s), near, far)


def within_interval(s: Tensor, near: Tensor, far: Tensor) -> Tensor:
    """(R, M) parameters, those outside the open interval (near, far) (R,) replaced by far."""
    inside = (s > near[:, None]) & (s < far[:, None])
    return torch.where(inside, s, far[:, None].expand_as(s))
