"""The shape transfer's entry points: :func:`shape_transfer`, :func:`shape_transfer_many`.

Each call checks its inputs (errors name the bad argument), applies the calibration tolerance
(:mod:`.tolerance`), fetches the ray plan of its method from the cache (:func:`plan_for`:
:mod:`.direct` or :mod:`.rectified`) and searches it (:mod:`.search`).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from crossview.geometry.camera import Camera
from crossview.geometry.sampling import DEFAULT_MAX_MEMORY_BYTES, roi_bounds
from crossview.geometry.transfer.direct import combined_direct_plan_cpu, direct_plan
from crossview.geometry.transfer.plans import PLAN_CACHE, RayPlan, combine_plans, select_rays
from crossview.geometry.transfer.rectified import rectified_plan
from crossview.geometry.transfer.search import search_rays, use_compiled_search
from crossview.geometry.transfer.tolerance import dilate_maps

METHODS = ("rectified", "direct")
# The default here is the paper's method (Eq. maxpool1). The trainer's is "direct"
# (crossview/train/spec/model.py, transfer_method): both compute the same transfer (docs/transfer.md),
# but a direct plan is composed from cached per-(target, source) pieces while a rectified plan
# depends on the whole ordered camera set, which random triplets rarely repeat, so training with
# "rectified" builds a plan almost every step (docs/spec.md has the measured cost).
DEFAULT_METHOD = "rectified"


# ------------------------------------------------------------------------------ public entry
def shape_transfer(
    target: Camera,
    sources: Sequence[Camera],
    source_probs: Tensor,
    roi,
    *,
    method: str = DEFAULT_METHOD,
    tolerance_px: float = 0.0,
    max_memory_bytes: int = DEFAULT_MAX_MEMORY_BYTES,
    robust: int = 0,
) -> Tensor:
    """Transfer source foreground beliefs to the target view (paper Eq. maxpool / maxpool1).

    Args:
        target: the target camera (pinhole, already cropped to network resolution).
        sources: the n source cameras; source i's map lives in its own pixel grid.
        source_probs: (..., n, H, W) foreground probabilities in [0, 1], float32 or float64,
            on any device; H, W must equal every source camera's height, width. Values
            above 1 are taken as they are (a sum of class probabilities rounds above 1);
            values below 0, NaN and infinities raise ValueError.
        roi: ``(min_xyz, max_xyz)`` or :class:`ROI`, the world box holding the subject.
        method: ``"rectified"`` (paper's Eq. maxpool1, the default here) or ``"direct"`` (ray
            sampling, the trainer's default: see ``DEFAULT_METHOD``). Both compute Eq. maxpool.
        tolerance_px: radius in source pixels of a max-pool applied to each source map first,
            absorbing calibration error; 0 disables it.
        max_memory_bytes: cap on the working memory of the search along rays.
        robust: how many bad views to tolerate: at every point of the ray, the ``robust``
            smallest source factors are left out of the product (the sources that carve the
            point most). On binary masks a point is carved only where more than ``robust``
            sources say background, so one wrong mask or calibration no longer carves the
            subject away. 0 (the default) is Eq. maxpool as is, bitwise. The result is
            nondecreasing in ``robust`` (an upper bound still) and differentiable (the gradient
            reaches the kept factors at each ray's winning point).

    Returns:
        (..., H_t, W_t) transferred beliefs, same dtype and device as ``source_probs``,
        differentiable with respect to it. Rays that miss the ROI are 0.

    Raises:
        ValueError naming the bad argument (``sources``, ``source_probs``, ``roi``, ...).
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    probs, lead = check_transfer_inputs(target, sources, source_probs, tolerance_px, max_memory_bytes)
    check_robust(robust)
    lo, hi = roi_bounds(roi)
    probs = dilate_maps(probs, tolerance_px)
    plan = plan_for(method, target, sources, lo, hi, probs.dtype, probs.device)
    out = search_rays(probs, plan, max_memory_bytes, robust=robust)
    return out.reshape(*lead, target.height, target.width)


def shape_transfer_many(
    jobs: Sequence[tuple[Camera, Sequence[Camera], Tensor]],
    roi,
    *,
    method: str = DEFAULT_METHOD,
    tolerance_px: float = 0.0,
    max_memory_bytes: int = DEFAULT_MAX_MEMORY_BYTES,
    robust: int = 0,
    wanted: Sequence[Tensor | None] | None = None,
) -> list[Tensor]:
    """Several transfers in one search: ``[shape_transfer(t, s, p, roi, ...) for t, s, p in jobs]``.

    jobs: ``(target, sources, source_probs)`` triples, every ``source_probs`` of the same shape
        (..., n, H, W), dtype and device (targets may differ in size). In training the 9
        transfers of an iteration's triplets are such a set: searching their rays together pays
        the per-call cost of the search once instead of 9 times.
    wanted: None, or one entry per job: None (every pixel) or a (H_t, W_t) bool tensor of the
        target pixels to search. The others are not searched and hold 1, the trivial upper
        bound, with no gradient. L_S reads a labeled target's bound only inside its mask
        (crossview.train.method.transfer_triplets).
    Returns one tensor per job, each exactly what :func:`shape_transfer` returns for it (the
    same samples win), differentiable with respect to its ``source_probs``; where ``wanted``
    leaves a pixel out, 1.

    Raises:
        ValueError naming the bad argument (``jobs[j]...``, ``roi``, ``method``, ...).
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    try:
        jobs = list(jobs)
    except TypeError:
        jobs = None
    if not jobs:
        raise ValueError("jobs: expected a non-empty sequence of (target, sources, source_probs)")
    check_robust(robust)
    lo, hi = roi_bounds(roi)
    maps, leads = [], []
    for j, job in enumerate(jobs):
        try:
            target, sources, source_probs = job
        except (TypeError, ValueError):
            raise ValueError(f"jobs[{j}]: expected (target, sources, source_probs)") from None
        try:
            probs, lead = check_transfer_inputs(target, sources, source_probs, tolerance_px, max_memory_bytes)
        except ValueError as exc:
            raise ValueError(f"jobs[{j}].{exc}") from None
        if maps and (probs.shape != maps[0].shape or probs.dtype != maps[0].dtype or probs.device != maps[0].device):
            raise ValueError(f"jobs[{j}].source_probs: expected {tuple(maps[0].shape)} {maps[0].dtype} on "
                             f"{maps[0].device} like jobs[0], got {tuple(probs.shape)} {probs.dtype} on {probs.device}")
        maps.append(dilate_maps(probs, tolerance_px))
        leads.append((*lead, target.height, target.width))
    selected = wanted_pixels(wanted, jobs)
    B, n, H, W = maps[0].shape
    maps = torch.stack(maps, 1).reshape(B, len(jobs) * n, H, W)
    if method == "direct" and use_compiled_search(maps):
        # The wanted rays only, selected while the plan is composed (the whole plan's selection
        # cost more than it saved: ~6 ms per training step in a profile, mostly tensor indexing).
        per_job = None if selected is None else np.split(selected.numpy(), np.cumsum(
            [job[0].height * job[0].width for job in jobs])[:-1])
        plan = combined_direct_plan_cpu([(job[0], list(job[1])) for job in jobs], lo, hi, maps.dtype, per_job)
    else:
        plan = combine_plans([plan_for(method, target, list(sources), lo, hi, maps.dtype, maps.device)
                              for target, sources, _ in jobs])
        if selected is not None:
            plan = select_rays(plan, selected)
    out = search_rays(maps, plan, max_memory_bytes, robust=robust)
    if selected is not None:
        out = torch.where(selected.to(out.device), out, out.new_ones(()))
    sizes = [job[0].height * job[0].width for job in jobs]
    return [part.reshape(shape) for part, shape in zip(out.split(sizes, dim=1), leads)]


def wanted_pixels(wanted, jobs) -> Tensor | None:
    """shape_transfer_many's ``wanted`` as one (pixels,) bool over the jobs' targets, job after
    job; None when every pixel is wanted. ValueError names the bad entry."""
    if wanted is None:
        return None
    wanted = list(wanted)
    if len(wanted) != len(jobs):
        raise ValueError(f"wanted: expected one entry per job ({len(jobs)}), got {len(wanted)}")
    if all(w is None for w in wanted):
        return None
    parts = []
    for j, (w, job) in enumerate(zip(wanted, jobs)):
        target = job[0]
        if w is None:
            parts.append(torch.ones(target.height * target.width, dtype=torch.bool))
            continue
        if not isinstance(w, Tensor) or w.dtype != torch.bool or tuple(w.shape) != (target.height, target.width):
            got = f"{tuple(w.shape)} {w.dtype}" if isinstance(w, Tensor) else type(w).__name__
            raise ValueError(f"wanted[{j}]: expected a bool tensor of the target's {target.height}x{target.width} "
                             f"pixels or None, got {got}")
        parts.append(w.reshape(-1).cpu())
    return torch.cat(parts)


# ------------------------------------------------------------------------------ plans by method
def plan_for(method: str, target: Camera, sources: Sequence[Camera], lo, hi, dtype, device) -> RayPlan:
    """The cached :class:`RayPlan` of one transfer by ``method`` (rectified falls back to direct)."""
    if method == "direct":
        def build() -> RayPlan:
            return direct_plan(target, sources, lo, hi, dtype, device)
    else:
        def build() -> RayPlan:
            plan = rectified_plan(target, sources, lo, hi, dtype, device)
            return plan if plan is not None else direct_plan(target, sources, lo, hi, dtype, device)
    return PLAN_CACHE.get(PLAN_CACHE.key(method, target, sources, lo, hi, dtype, device), build)


# ------------------------------------------------------------------------------ input checks
def check_robust(robust) -> None:
    """``robust`` must be an int >= 0 (a count of sources; bool is refused)."""
    if isinstance(robust, bool) or not isinstance(robust, int) or robust < 0:
        raise ValueError(f"robust: expected a number of sources >= 0, got {robust!r}")


def check_map_values(source_probs: Tensor) -> None:
    """Every value finite and >= 0, else ValueError naming ``source_probs``.

    Values above 1 are accepted: ``subject_probability`` (a softmax's subject channels summed)
    rounds above 1, and both searches find the reference's winners on such maps (the compiled
    one takes its early exit only when every value is in [0, 1]; the tensor search bounds what
    it cannot bound by the largest value). Values below 0 are no beliefs and break the tensor
    search's bounds (a product of upper bounds bounds nothing when a factor is negative); NaN
    and infinities (inf * 0) make the max ill-defined. So both searches get the same maps,
    checked here, before either is chosen.
    """
    if source_probs.numel() == 0:
        return
    low, high = torch.aminmax(source_probs.detach())  # NaN propagates: fails both tests
    if not bool((low >= 0) & (high < math.inf)):
        raise ValueError(f"source_probs: expected finite values >= 0 (beliefs), got values from "
                         f"{float(low)} to {float(high)}")


def check_transfer_inputs(target, sources, source_probs, tolerance_px, max_memory_bytes):
    """Validate arguments; return source_probs flattened to (B, n, H, W) and the leading shape."""
    if not isinstance(target, Camera):
        raise ValueError(f"target: expected a Camera, got {type(target).__name__}")
    sources = list(sources) if not isinstance(sources, Camera) else None
    if not sources or not all(isinstance(c, Camera) for c in sources):
        raise ValueError("sources: expected a non-empty sequence of Camera")
    if not isinstance(source_probs, Tensor):
        raise ValueError(f"source_probs: expected a torch.Tensor, got {type(source_probs).__name__}")
    if source_probs.dtype not in (torch.float32, torch.float64):
        raise ValueError(f"source_probs: expected float32 or float64, got {source_probs.dtype}")
    n = len(sources)
    if source_probs.ndim < 3 or source_probs.shape[-3] != n:
        raise ValueError(f"source_probs: expected shape (..., n={n}, H, W), got {tuple(source_probs.shape)}")
    check_map_values(source_probs)
    H, W = source_probs.shape[-2:]
    for i, cam in enumerate(sources):
        if not cam.is_pinhole:
            raise ValueError(f"sources[{i}]: camera {cam.name!r} has distortion; undistort at import")
        if (cam.height, cam.width) != (H, W):
            raise ValueError(f"source_probs: maps are {W}x{H} but sources[{i}] ({cam.name!r}) is "
                             f"{cam.width}x{cam.height}")
    if not target.is_pinhole:
        raise ValueError(f"target: camera {target.name!r} has distortion; undistort at import")
    if not (isinstance(tolerance_px, (int, float)) and math.isfinite(tolerance_px) and tolerance_px >= 0):
        raise ValueError(f"tolerance_px: expected a finite number >= 0, got {tolerance_px!r}")
    if not (isinstance(max_memory_bytes, (int, float)) and max_memory_bytes > 0):
        raise ValueError(f"max_memory_bytes: expected a positive number, got {max_memory_bytes!r}")
    lead = tuple(source_probs.shape[:-3])
    return source_probs.reshape(-1, n, H, W), lead
