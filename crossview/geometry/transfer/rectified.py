"""The ``rectified`` method's ray plans: paper Eq. maxpool1, with exact correspondences.

Rectify the pair (target, first source) (:func:`crossview.geometry.rectify.rectify_pair`).
In the rectified frame both cameras share ``K_rect`` and ``R_rect`` and the baseline is the x
axis, so the ray of a target pixel with rectified coordinates ``(u_t, v_t)`` is the row ``v_t``
of the rectified first source, and its point at rectified depth ``Z`` sits at column

    u = u_t - f B / Z          (disparity d = u_t - u = f B / Z > 0).

The max of Eq. maxpool therefore runs over that row's columns, restricted to the disparity
range the ROI allows (the ray's ROI interval mapped to columns). The supremum is taken at the
row's integer columns, subdivided by an integer factor per ray where some source would
otherwise move by more than one pixel between samples.

Other sources, exactly. In homogeneous world coordinates the row's point is
``X(u) = [(u_t - u) C_t + f B D ; u_t - u]`` (``C_t`` the target center, ``D`` its ray scaled to
unit rectified depth): affine in u. Its projection ``P_i X(u)`` is affine in u too, so the
position in source i is a 1D homography of the column, ``x_i(u) = (alpha_i + u beta_i) /
(gamma_i + u delta_i)``. Appendix A of the paper uses the affine form ``a_i u + b_i``. That
is exact only when source i is rectified onto the same plane as the first source (all centers
on the baseline, the rows parallel): then ``gamma_i + u delta_i`` is constant along the row.
For any other rig (a ring, a dome, handheld cameras) the denominator, source i's depth of the
point, changes along the row, and the affine form's error grows with the depth range the ROI
spans; we evaluate the homography exactly, at no extra cost.

Sampling exactly. Every source map, the first included, is sampled at the point's exact
position in its own (unrectified) pixel grid, the same conservative interpolation as
``direct``: resampling the first source into a rectified image first would interpolate twice,
which blurs binary masks at their edges and costs the upper bound. So this method and
``direct`` compute the same function (Eq. maxpool) and differ only in where they put samples.

Degenerate pairs. Where the pair cannot be rectified (the baseline is parallel to the target's
viewing direction, or part of the target image lies beyond the rectified horizon), or the
target camera sits inside the ROI (columns then run to infinity), the transfer falls back to
the ``direct`` method, which has no such cases.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from crossview.geometry.camera import Camera
from crossview.geometry.rectify import rectify_pair
from crossview.geometry.sampling import projection_tensors, ray_box_interval, target_rays
from crossview.geometry.transfer.plans import MAX_STEP_PX, PlanCache, RayPlan, bytes_of, camera_key, source_speed


def rectified_plan(target: Camera, sources: Sequence[Camera], lo, hi, dtype, device, *,
                   pieces: PlanCache | None = None) -> RayPlan | None:
    """Sample positions of the rectified method: the row's columns, subdivided per ray.

    Returns None where the pair (target, sources[0]) cannot be rectified or the target sits
    inside the ROI; the caller then falls back to the direct plan.

    pieces: a cache (:class:`.plans.PlanCache`) of each source's pixel-speed bound on the
    ROI rays, the costly part of a plan (about 70% of it: ``source_speed``), which depends only
    on (target, sources[0], that source, ROI, dtype, device). Plans of source sets that share
    the target and first source reuse them: the rounds of the calibration check's per-view
    rule, whose source sets shrink round by round (crossview/check_search.py ``plan_of``). The
    plan is the same, bitwise (the same elementwise operations, on the ROI rays only).
    """
    if np.all(target.center >= lo) and np.all(target.center <= hi):
        return None
    try:
        rect = rectify_pair(target, sources[0])
    except ValueError:
        return None

    origin, dirs = target_rays(target, dtype, device)  # X = C + s d, s = target depth
    near, far = ray_box_interval(origin, dirs, lo, hi)
    hits = far >= near

    R_rect = torch.as_tensor(rect.R_rect, dtype=dtype, device=device)
    K_rect = torch.as_tensor(rect.K_rect, dtype=dtype, device=device)
    fB = float(rect.K_rect[0, 0] * rect.baseline)
    # Rectified depth per unit target depth, and the pixel's rectified coordinates.
    rect_dirs = dirs @ R_rect.T  # (P, 3), z = Z / s
    kappa = rect_dirs[:, 2]
    if not bool((kappa > 0).all()):  # rectify_pair guarantees it; guard the division anyway
        return None
    rect_pix = rect_dirs @ K_rect.T
    u_t = rect_pix[:, 0] / rect_pix[:, 2]
    D = dirs / kappa[:, None]  # ray direction scaled to unit rectified depth

    # Columns of the ROI interval: u = u_t - fB / Z, Z = s kappa, increasing with s.
    u_near = u_t - fB / (near.clamp_min(1e-300) * kappa)
    u_far = u_t - fB / (far.clamp_min(1e-300) * kappa)
    hits = hits & torch.isfinite(u_near) & torch.isfinite(u_far)
    u_near = torch.where(hits, u_near, torch.zeros_like(u_near))
    u_far = torch.where(hits, u_far, torch.zeros_like(u_far))

    # Homogeneous projections, affine in the column: P_i X(u) = a_i + u b_i.
    origin_h = torch.cat([origin, origin.new_ones(1)])
    D_h = torch.cat([D, D.new_zeros(D.shape[0], 1)], 1)
    a, b = [], []
    for cam in sources:
        P = projection_tensors(cam, dtype, device)
        c = P @ origin_h  # (3,)
        a.append(u_t[:, None] * c + fB * (D_h @ P.T))
        b.append((-c).expand(D.shape[0], 3))

    # Subdivide the column step by an integer factor so every source moves <= 1 px per step.
    # Only the ROI rays are kept (RayPlan.from_rays' selection and order), so the rest is
    # computed on them: elementwise, the same values as on every ray.
    rays = torch.nonzero(hits).squeeze(1)
    where = None if pieces is None else (camera_key(target), camera_key(sources[0]), bytes_of(lo), bytes_of(hi),
                                         dtype, str(device))
    speed = torch.ones_like(u_near[rays])  # one rectified column per step at least
    for i, cam in enumerate(sources):
        def build(i=i, cam=cam):  # the bound on every ray (as always computed), kept on the ROI rays
            return (source_speed(a[i], b[i], u_near, u_far, cam)[rays],)
        piece = build() if pieces is None else pieces.get(("rectified speed", camera_key(cam), *where), build)
        speed = torch.maximum(speed, piece[0])
    u_near, u_far = u_near[rays], u_far[rays]
    per_column = torch.ceil(speed / MAX_STEP_PX)
    first_j = torch.ceil(u_near * per_column)
    last_j = torch.floor(u_far * per_column)
    counts = (last_j - first_j + 1).clamp_min(1).long()
    single = last_j < first_j  # interval shorter than a step: its middle
    first = torch.where(single, (u_near + u_far) / 2, first_j / per_column)
    step = 1.0 / per_column
    # RayPlan.from_rays on the ROI rays: sorted by sample count (stable).
    order = torch.argsort(counts, stable=True)
    rays = rays[order]
    return RayPlan(rays, torch.stack([x[rays] for x in a]), torch.stack([x[rays] for x in b]),
                   first[order].contiguous(), step[order].contiguous(), counts[order].contiguous(),
                   int(hits.shape[0]))
