"""The rig's region of interest (ROI) and the square crop boxes it projects to.

The ROI is an axis-aligned world box holding the subject (docs/architecture.md). Either the rig gives it,
or :func:`estimate_roi` estimates it as the bounding box of the binary visual hull of the
available masks. Each view is then cropped to the square box around the ROI's projection
(:func:`crop_box`; in training cut to the image), resized to the network's input (200 pixels by default, paper Appendix A,
``^c H_b``); the cropped camera is ``camera.cropped(box, size)``.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from crossview.geometry.camera import Camera
from crossview.geometry.rig import ROI, Rig

# The 8 corners of the unit cube centered at the origin, as offsets in units of a voxel step.
_CUBE = np.array([[(i >> 2 & 1) - 0.5, (i >> 1 & 1) - 0.5, (i & 1) - 0.5] for i in range(8)])


# ----------------------------------------------------------------------------- ROI estimation
def default_search_box(cameras: Sequence[Camera]) -> ROI:
    """A world box that should hold whatever the cameras look at.

    The box around all camera centers and the point nearest (least squares) to all optical
    axes, which for an inward-looking rig is where they converge; then grown on every side by
    half its largest extent, so that a flat rig (a ring, a ceiling) still gets depth.
    """
    points = [c.center for c in cameras]
    # Nearest point to the lines c + s d: sum (I - d d^T) X = sum (I - d d^T) c.
    A, b = np.zeros((3, 3)), np.zeros(3)
    for cam in cameras:
        d = cam.R[2]
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ cam.center
    if np.linalg.cond(A) < 1e8:  # parallel axes have no convergence point
        points.append(np.linalg.solve(A, b))
    points = np.asarray(points)
    lo, hi = points.min(axis=0), points.max(axis=0)
    grow = 0.5 * max(float((hi - lo).max()), 1e-3)
    return ROI(lo - grow, hi + grow)


def _check_views(cameras: Sequence[Camera], masks: Sequence[np.ndarray]) -> list[np.ndarray]:
    if len(cameras) != len(masks):
        raise ValueError(f"masks: got {len(masks)} masks for {len(cameras)} cameras")
    if len(cameras) < 2:
        raise ValueError(f"cameras: a visual hull needs at least 2 views, got {len(cameras)}")
    checked = []
    for cam, mask in zip(cameras, masks):
        mask = np.asarray(mask)
        if mask.shape != (cam.height, cam.width):
            raise ValueError(f"camera {cam.name!r}: mask shape {mask.shape} does not match the "
                             f"camera's image (height, width) = {(cam.height, cam.width)}")
        if not cam.is_pinhole:
            raise ValueError(f"camera {cam.name!r} has distortion; undistort cameras and masks "
                             "first (Camera.undistort_mask)")
        checked.append(mask.astype(bool))
    return checked


def _carve(cameras: Sequence[Camera], integrals: Sequence[np.ndarray], lo: np.ndarray,
           hi: np.ndarray, resolution: int, min_views: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Bounding box of the voxels of ``[lo, hi]`` (``resolution`` per axis) that survive carving.

    A camera *sees* a voxel when the voxel's center projects into its image, in front of it.
    A camera *carves* a voxel it sees, wholly in front of it, when the part of the voxel's
    projection inside the image covers no mask pixel. This is conservative up to the image
    border: a voxel holding a point of the visual hull that this camera sees is never carved.
    (Waiting for the whole projection to be inside the image would be exactly conservative but
    never carves the large voxels near the cameras, and the search box holds the cameras.)
    A voxel is kept iff no camera carves it and at least ``min_views`` see it.
    """
    step = (hi - lo) / resolution
    axes = [lo[k] + (np.arange(resolution) + 0.5) * step[k] for k in range(3)]
    centers = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    seen = np.zeros(len(centers), dtype=np.int32)
    for cam, integral in zip(cameras, integrals):
        P = cam.P
        # Homogeneous projections are affine in the point: corner = center + P[:, :3] offset.
        center_h = centers @ P[:, :3].T + P[:, 3]
        corners_h = center_h[:, None, :] + (_CUBE * step) @ P[:, :3].T  # (N, 8, 3)
        depth = corners_h[..., 2]
        in_front = np.all(depth > 1e-9, axis=1)
        safe = np.where(depth > 1e-9, depth, 1.0)
        u, v = corners_h[..., 0] / safe, corners_h[..., 1] / safe
        u0, u1, v0, v1 = u.min(axis=1), u.max(axis=1), v.min(axis=1), v.max(axis=1)
        W, H = cam.width, cam.height
        # Pixel i spans [i - 0.5, i + 0.5]; the footprint covers pixels ceil(u0-.5)..floor(u1+.5).
        i0 = np.clip(np.ceil(u0 - 0.5), 0, W - 1).astype(np.int64)
        i1 = np.clip(np.floor(u1 + 0.5), 0, W - 1).astype(np.int64)
        j0 = np.clip(np.ceil(v0 - 0.5), 0, H - 1).astype(np.int64)
        j1 = np.clip(np.floor(v1 + 0.5), 0, H - 1).astype(np.int64)
        covered = (integral[j1 + 1, i1 + 1] - integral[j0, i1 + 1]
                   - integral[j1 + 1, i0] + integral[j0, i0])
        cd = center_h[:, 2]
        cu = center_h[:, 0] / np.where(cd > 1e-9, cd, 1.0)
        cv = center_h[:, 1] / np.where(cd > 1e-9, cd, 1.0)
        sees = (cd > 1e-9) & (cu >= -0.5) & (cu <= W - 0.5) & (cv >= -0.5) & (cv <= H - 0.5)
        carved = in_front & sees & (covered == 0)
        keep = ~carved
        centers, seen = centers[keep], seen[keep] + sees[keep]
        if len(centers) == 0:
            return None
    centers = centers[seen >= min_views]
    if len(centers) == 0:
        return None
    return centers.min(axis=0) - step / 2, centers.max(axis=0) + step / 2


def estimate_roi(cameras: Sequence[Camera], masks: Sequence[np.ndarray], *, search: ROI | None = None,
                 resolution: int = 64, margin: float = 0.05, refinements: int = 2,
                 min_views: int = 2) -> ROI:
    """The bounding box of the binary visual hull of ``masks``, padded by ``margin``.

    cameras: pinhole cameras (at least 2); masks: one (H, W) array per camera, nonzero =
        foreground, in that camera's image size.
    search: the world box to carve; default :func:`default_search_box`. The hull is clipped to
        it, so a search box that misses part of the subject gives too small an ROI.
    resolution: voxels per axis at every level. The first level carves ``search``; each of the
        ``refinements`` levels carves the previous level's kept box grown by one voxel, so the
        final voxel is about ``extent / resolution`` of the subject's own extent.
    margin: the result is padded by ``margin`` times its extent on every side (ROI.padded).

    min_views: cameras that must see a point for it to count (default 2, the least that makes
        a hull).

    A point belongs to the hull iff it projects onto foreground in every camera whose image it
    projects into, and at least ``min_views`` cameras see it (no evidence is not evidence of
    background, docs/architecture.md). With narrow fields of view, points near the cameras are seen by
    few views, and two views that both look through the subject keep a "phantom" cone there:
    raise ``min_views`` for such rigs (on the Middlebury dino ring of 15 views, 2 gives a box
    about ten times too large, 3 or 4 two to four times, 8 one within 1.5 times the tight box;
    see docs/geometry.md).
    Carving tests whole voxels against the masks (see ``_carve``): the result contains the hull
    (up to points near an image border) and exceeds it by about one or two final voxels, or one
    pixel's footprint, per side before padding.
    Raises ValueError naming the camera whose mask does not match, and when the hull is empty.
    """
    masks = _check_views(cameras, masks)
    if isinstance(resolution, bool) or int(resolution) != resolution or resolution < 2:
        raise ValueError(f"resolution must be an integer >= 2, got {resolution!r}")
    if not margin >= 0:
        raise ValueError(f"margin must be >= 0, got {margin!r}")
    if isinstance(min_views, bool) or int(min_views) != min_views or not 1 <= min_views <= len(cameras):
        raise ValueError(f"min_views must be an integer in 1..{len(cameras)}, got {min_views!r}")
    if isinstance(refinements, bool) or int(refinements) != refinements or refinements < 0:
        raise ValueError(f"refinements must be a non-negative integer, got {refinements!r}")
    box = search if search is not None else default_search_box(cameras)
    if not isinstance(box, ROI):
        raise ValueError(f"search must be an ROI, got {type(box).__name__}")
    # Summed-area tables: mask pixels in any rectangle in O(1).
    integrals = [np.pad(m.astype(np.int64).cumsum(0).cumsum(1), ((1, 0), (1, 0))) for m in masks]

    lo, hi = box.min, box.max
    for level in range(int(refinements) + 1):
        found = _carve(cameras, integrals, lo, hi, int(resolution), int(min_views))
        if found is None:
            raise ValueError(f"the visual hull of the masks is empty inside the search box "
                             f"{np.round(lo, 4).tolist()} .. {np.round(hi, 4).tolist()} (level {level}): "
                             "masks and calibration disagree, or the box misses the subject")
        kept_lo, kept_hi = found
        if level < refinements:
            step = (hi - lo) / resolution
            lo, hi = kept_lo - step, kept_hi + step
    return ROI(kept_lo, kept_hi).padded(margin)


# ----------------------------------------------------------------------------- crop boxes
def _as_roi(roi) -> ROI:
    if isinstance(roi, ROI):
        return roi
    try:
        lo, hi = roi
    except (TypeError, ValueError):
        raise ValueError(f"roi must be an ROI or (min, max), got {roi!r}") from None
    return ROI(lo, hi)


def _place(center: float, side: float, need_lo: float, need_hi: float, extent: int) -> float:
    """Center of a box of ``side`` along one axis; see :func:`crop_box` for the rule."""
    # Positions that keep the whole image side [-0.5, extent - 0.5] as covered as possible:
    # inside it when the box fits, covering it when the box is larger.
    a, b = -0.5 + side / 2, extent - 0.5 - side / 2
    center = float(np.clip(center, min(a, b), max(a, b)))
    # Never uncover any of the ROI's projection.
    return float(np.clip(center, need_hi - side / 2, need_lo + side / 2))


CROP_MODES = ("clipped", "square")


def crop_box(camera: Camera, roi, *, margin: float = 0.1,
             mode: str = "square") -> tuple[float, float, float, float]:
    """Crop box ``(x0, y0, x1, y1)`` around the projection of ``roi`` in ``camera``.

    Box edges are in pixel coordinates (pixel i spans [i - 0.5, i + 0.5]), as
    :meth:`Camera.cropped` and :func:`crop_image` take them.
    1. Project the ROI's 8 corners (all must be in front of the camera: a box is convex, so
       its projection is the hull of its corners') and take their bounding box, w x h.
    2. Side = ``max(w, h) * (1 + 2 margin)``: ``margin`` of the larger extent on each side.
    3. Center the square on the projection, then slide it along each axis the least that makes
       it lie inside the image when it fits (side <= image size), or cover the whole image
       when it does not, but never so far that part of the projection leaves the box. The
       box may still extend past the image (the crop is then zero-padded); sliding only
       trades needless padding for image content.
    4. ``mode="clipped"`` (what training uses): cut that square to the image. Nothing of the
       network's input is then spent on padding, which holds no evidence (docs/architecture.md); a box cut
       on one axis is no longer square, and its crop, resized to a square input, scales the two
       axes differently (``K' = H_crop K`` is anisotropic; the transfer is exact for any K).
       The cut box still holds all of the ROI's projection that lies in the image. When none
       of the ROI is in the image, the square is kept. ``mode="square"``: step 3's box.
    Raises ValueError naming the camera when a corner is not in front of it.
    """
    roi = _as_roi(roi)
    if not margin >= 0:
        raise ValueError(f"margin must be >= 0, got {margin!r}")
    if mode not in CROP_MODES:
        raise ValueError(f"mode must be one of {CROP_MODES}, got {mode!r}")
    uv, depth = camera.project(roi.corners)
    if np.any(depth <= 1e-9):
        raise ValueError(f"camera {camera.name!r}: {int(np.sum(depth <= 1e-9))} of the ROI's 8 corners "
                         "are not in front of the camera; the ROI cannot be cropped in this view")
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    side = float((hi - lo).max()) * (1 + 2 * margin)
    if side <= 0:
        raise ValueError(f"camera {camera.name!r}: the ROI projects to a single point")
    cx = _place((lo[0] + hi[0]) / 2, side, lo[0], hi[0], camera.width)
    cy = _place((lo[1] + hi[1]) / 2, side, lo[1], hi[1], camera.height)
    box = (cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2)
    if mode == "clipped":
        clipped = (max(box[0], -0.5), max(box[1], -0.5),
                   min(box[2], camera.width - 0.5), min(box[3], camera.height - 0.5))
        if clipped[2] > clipped[0] and clipped[3] > clipped[1]:
            box = clipped
    return box


def crop_in_image(box, size: int | tuple[int, int], width: int, height: int) -> np.ndarray:
    """(out_h, out_w) bool: the crop pixels whose center lies inside the original image.

    Every other pixel of a crop is padding: no evidence of anything (docs/architecture.md), so a map read
    as a shape-transfer source must hold 1 there (``crossview.train.data.no_evidence_outside``).
    ``box`` as :func:`crop_box` returns it, ``width`` x ``height`` the original image.
    """
    x0, y0, x1, y1 = (float(v) for v in box)
    out_w, out_h = (size, size) if np.isscalar(size) else size
    # Crop pixel j's center is at x0 + (j + 1/2) s in the original image (crop_homography).
    u = x0 + (np.arange(out_w) + 0.5) * (x1 - x0) / out_w
    v = y0 + (np.arange(out_h) + 0.5) * (y1 - y0) / out_h
    inside_u = (u >= -0.5) & (u < width - 0.5)
    inside_v = (v >= -0.5) & (v < height - 0.5)
    return inside_v[:, None] & inside_u[None, :]


def in_image_share(box, width: int, height: int) -> float:
    """Share of the crop box's area that lies inside the ``width`` x ``height`` image."""
    x0, y0, x1, y1 = (float(v) for v in box)
    w = max(0.0, min(x1, width - 0.5) - max(x0, -0.5))
    h = max(0.0, min(y1, height - 0.5) - max(y0, -0.5))
    return w * h / ((x1 - x0) * (y1 - y0))


def crop_boxes(rig: Rig, roi=None, *, margin: float = 0.1,
               mode: str = "square") -> dict[str, tuple[float, float, float, float]]:
    """:func:`crop_box` of every camera of ``rig``, by name; ``roi`` defaults to the rig's."""
    roi = roi if roi is not None else rig.roi
    if roi is None:
        raise ValueError(f"rig {rig.name!r} has no ROI; pass one or estimate it (estimate_roi)")
    return {cam.name: crop_box(cam, roi, margin=margin, mode=mode) for cam in rig}


def crop_camera(camera: Camera, roi, size: int = 200, margin: float = 0.1,
                mode: str = "square") -> tuple[Camera, tuple[float, float, float, float]]:
    """The cropped camera ``camera.cropped(box, size)`` and its :func:`crop_box`."""
    box = crop_box(camera, roi, margin=margin, mode=mode)
    return camera.cropped(box, size), box
