"""The ``direct`` method's ray plans: sample each target ray uniformly in depth inside the ROI.

The plan of a (target, sources) set is composed from pieces cached separately in
``PIECE_CACHE``: the target's rays through the ROI, and per (target, source) those rays'
projections and pixel-speed bound (:func:`direct_plan` says why).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from crossview.geometry.camera import Camera
from crossview.geometry.sampling import projection_tensors, ray_box_interval, target_rays
from crossview.geometry.transfer.plans import MAX_STEP_PX, PIECE_CACHE, RayPlan, bytes_of, camera_key, source_speed


def direct_plan(target: Camera, sources: Sequence[Camera], lo, hi, dtype, device) -> RayPlan:
    """Sample positions of the ``direct`` method.

    Samples are uniform in the target depth s on the ray's ROI interval, with a count per ray
    chosen from :func:`.plans.max_pixel_speed` so that consecutive samples project at most
    ``MAX_STEP_PX`` apart in every source that sees them: the projection is projective in s,
    its speed is monotone along the ray, and the bound at the interval's nearer end holds for
    the whole interval.

    The plan is composed from pieces cached separately (``PIECE_CACHE``): the target's rays
    through the ROI, and per (target, source) the rays' projections and pixel-speed bound. In
    training the ordered camera sets of random triplets rarely repeat (3360 with 16 cameras),
    but their (target, source) pairs do (240), and composing costs a few elementwise operations.
    """
    roi_rays, pieces = direct_pieces(target, sources, lo, hi, dtype, device)
    rays, near, far = roi_rays[:3]
    speed = pieces[0][2]
    for piece in pieces[1:]:
        speed = torch.maximum(speed, piece[2])
    length = far - near
    counts = torch.ceil(length * speed / MAX_STEP_PX).long().clamp_min(0) + 1
    # counts samples from near to far inclusive; a single sample sits mid-interval.
    step = torch.where(counts > 1, length / (counts - 1).clamp_min(1), torch.zeros_like(length))
    first = torch.where(counts > 1, near, (near + far) / 2)
    return RayPlan(rays, torch.stack([p[0] for p in pieces]), torch.stack([p[1] for p in pieces]),
                   first, step, counts, target.height * target.width)


def direct_pieces(target: Camera, sources: Sequence[Camera], lo, hi, dtype, device):
    """The cached pieces of a direct plan: the target's ROI rays (:func:`_rays_through_roi`) and
    per source its projections and speed bound (:func:`_source_piece`)."""
    where = (camera_key(target), bytes_of(lo), bytes_of(hi), dtype, str(device))
    roi_rays = PIECE_CACHE.get(("rays", *where), lambda: _rays_through_roi(target, lo, hi, dtype, device))
    pieces = [PIECE_CACHE.get(("source", camera_key(cam), *where), lambda cam=cam: _source_piece(roi_rays, cam))
              for cam in sources]
    return roi_rays, pieces


def combined_direct_plan_cpu(jobs: Sequence[tuple[Camera, Sequence[Camera]]], lo, hi, dtype,
                             wanted: Sequence[np.ndarray | None] | None = None) -> RayPlan:
    """``combine_plans([direct_plan(t, s, ...) for t, s in jobs])`` on the CPU, bitwise, in numpy.

    The training step's 9 transfers each need a plan; composing them with tensor operations
    cost ~0.2 ms each plus ~1 ms to concatenate (eager PyTorch pays microseconds per call),
    numpy's elementwise float32 arithmetic is the same IEEE arithmetic at a fraction of the
    overhead (tests compare the two field by field).

    ``wanted``: per job None or a (H_t * W_t,) bool array; only the wanted pixels' rays are
    composed, which is ``plans.select_rays`` of the whole plan (every field is per ray and
    elementwise) without first building the rays it drops.
    """
    np_float = np.float32 if dtype == torch.float32 else np.float64
    parts = [direct_pieces(target, sources, lo, hi, dtype, "cpu") for target, sources in jobs]
    n = len(parts[0][1])
    wanted = list(wanted) if wanted is not None else [None] * len(jobs)
    # Row indices of each job's wanted rays (np.take with indices: ~3x faster than a boolean mask here).
    kept = [None if w is None else np.flatnonzero(w[roi_rays[0].numpy()]) for w, (roi_rays, _) in zip(wanted, parts)]
    sizes = [roi_rays[0].shape[0] if k is None else int(k.shape[0]) for k, (roi_rays, _) in zip(kept, parts)]
    total = sum(sizes)
    # Filled in place, job after job (no per-job stacking and concatenating).
    rays = np.empty(total, np.int64)
    a, b = np.empty((n, total, 3), np_float), np.empty((n, total, 3), np_float)
    first, step = np.empty(total, np_float), np.empty(total, np_float)
    counts = np.empty(total, np.int64)
    job = np.repeat(np.arange(len(jobs), dtype=np.int32), sizes)
    start, offset = 0, 0
    for (target, _), (roi_rays, pieces), size, keep in zip(jobs, parts, sizes, kept):
        if len(pieces) != n:
            raise ValueError(f"jobs: every job needs {n} sources like jobs[0], got {len(pieces)}")
        end = start + size

        def rows(x):  # this job's per-ray array, on the wanted rays only
            return x.numpy() if keep is None else np.take(x.numpy(), keep, axis=0)

        near, far = rows(roi_rays[1]), rows(roi_rays[2])
        speed = rows(pieces[0][2])
        for i, piece in enumerate(pieces):
            a[i, start:end], b[i, start:end] = rows(piece[0]), rows(piece[1])
            if i:
                speed = np.maximum(speed, rows(piece[2]))
        length = far - near
        count = np.maximum(np.ceil(length * speed / np_float(MAX_STEP_PX)).astype(np.int64), 0) + 1
        many = count > 1
        step[start:end] = np.where(many, length / np.maximum(count - 1, 1).astype(np_float), np_float(0))
        first[start:end] = np.where(many, near, (near + far) / np_float(2))
        counts[start:end] = count
        rays[start:end] = rows(roi_rays[0]) + offset
        start, offset = end, offset + target.height * target.width
    return RayPlan(rays=torch.from_numpy(rays), a=torch.from_numpy(a), b=torch.from_numpy(b),
                   first=torch.from_numpy(first), step=torch.from_numpy(step), counts=torch.from_numpy(counts),
                   pixels=offset, job=torch.from_numpy(job) if len(jobs) > 1 else None)


def _rays_through_roi(target: Camera, lo, hi, dtype, device):
    """The target pixels whose rays meet the ROI (R,), their intervals near, far (R,), the
    target's center (3,) and those rays' directions (R, 3)."""
    origin, dirs = target_rays(target, dtype, device)
    near, far = ray_box_interval(origin, dirs, lo, hi)
    rays = torch.nonzero(far >= near).squeeze(1)
    return rays, near[rays], far[rays], origin, dirs[rays]


def _source_piece(roi_rays, source: Camera):
    """Homogeneous projections a, b (R, 3) of the ROI rays' ``C + s d`` (:func:`_rays_through_roi`)
    in ``source``, and the rays' pixel-speed bound there (R,) (0 where the source does not see the ray)."""
    _, near, far, origin, dirs = roi_rays
    origin_h = torch.cat([origin, origin.new_ones(1)])
    dirs_h = torch.cat([dirs, dirs.new_zeros(dirs.shape[0], 1)], 1)
    P = projection_tensors(source, dirs.dtype, dirs.device)
    a = (P @ origin_h).expand(dirs.shape[0], 3).contiguous()
    b = dirs_h @ P.T
    return a, b, source_speed(a, b, near, far, source)
