"""A rectified plan composed from cached per-source pieces is the plan built from scratch, bitwise.

``crossview check --robust views`` builds a rectified plan per target and round, the source set
shrinking by the flagged views each round (docs/benchmarks.md "The calibration check"); the
costly part of a plan is each source's pixel-speed bound (``source_speed``), which depends only on
(target, first source, that source, ROI, dtype, device). ``rectified_plan(..., pieces=cache)``
keeps those bounds in ``cache`` so later plans with the same pair reuse them.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from crossview.geometry.rectify import rectify_pair
from crossview.geometry.sampling import projection_tensors, ray_box_interval, roi_bounds, target_rays
from crossview.geometry.transfer import PlanCache
from crossview.geometry.transfer.plans import MAX_STEP_PX, RayPlan, source_speed
from crossview.geometry.transfer.rectified import rectified_plan
from crossview.synth import make_scene


def rectified_plan_before(target, sources, lo, hi, dtype, device):
    """rectified_plan as it was before it took pieces (every ray, then RayPlan.from_rays): the reference."""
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
    speed = torch.ones_like(u_t)  # one rectified column per step at least
    for i, cam in enumerate(sources):
        speed = torch.maximum(speed, source_speed(a[i], b[i], u_near, u_far, cam))
    per_column = torch.ceil(speed / MAX_STEP_PX)
    first_j = torch.ceil(u_near * per_column)
    last_j = torch.floor(u_far * per_column)
    counts = (last_j - first_j + 1).clamp_min(1).long()
    single = last_j < first_j  # interval shorter than a step: its middle
    first = torch.where(single, (u_near + u_far) / 2, first_j / per_column)
    step = 1.0 / per_column
    counts = torch.where(hits, counts, torch.zeros_like(counts))
    return RayPlan.from_rays(a, b, first, step, counts, hits)


def assert_same_plan(a, b):
    assert a.pixels == b.pixels and (a.job is None) == (b.job is None)
    for name in ("rays", "a", "b", "first", "step", "counts"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape and torch.equal(x, y), name


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_plans_from_cached_pieces_equal_plans_from_scratch(dtype):
    scene = make_scene(rig="handheld", cameras=8, frames=1, size=(64, 48), seed=1, calib_noise=0.0)
    cams = scene.rig.cameras
    lo, hi = roi_bounds(scene.rig.roi)
    cache = PlanCache()
    built = 0
    # Rounds of the per-view rule: every target, then again with views left out.
    for left_out in ((), (cams[5].name,), (cams[5].name, cams[2].name)):
        active = [c for c in cams if c.name not in left_out]
        for target in active:
            sources = [c for c in active if c is not target]
            expected = rectified_plan_before(target, sources, lo, hi, dtype, "cpu")
            if expected is not None:
                assert_same_plan(rectified_plan(target, sources, lo, hi, dtype, "cpu"), expected)
            got = rectified_plan(target, sources, lo, hi, dtype, "cpu", pieces=cache)
            assert (expected is None) == (got is None)
            if expected is not None:
                built += 1
                assert_same_plan(got, expected)
    assert built >= 6
    # The later rounds reuse the first round's pieces: one miss per (target, first, source).
    assert cache.hits > cache.misses > 0
