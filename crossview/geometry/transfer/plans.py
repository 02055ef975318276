"""Ray plans: where a transfer samples each target ray, and the caches that keep them.

A :class:`RayPlan` depends only on the cameras, the ROI, the dtype and the device, never on the
maps, so it is built once per camera set and cached (``PLAN_CACHE``, by method; the direct
method's per-camera-pair pieces in ``PIECE_CACHE``). The sampling density is one rule for both
methods: consecutive samples project at most ``MAX_STEP_PX`` apart in every source that sees
them (:func:`source_speed` bounds the projection's speed on the part of a ray a source sees).
The plans themselves are built in :mod:`.direct` and :mod:`.rectified`.
"""
from __future__ import annotations

import math
import threading
from collections import OrderedDict
from typing import NamedTuple, Sequence

import numpy as np
import torch
from torch import Tensor

from crossview.geometry.camera import Camera
from crossview.geometry.sampling import MIN_DEPTH

# Largest distance, in source pixels, between the projections of two consecutive samples.
MAX_STEP_PX = 0.5


class RayPlan(NamedTuple):
    """Where a transfer samples, independent of the maps (so it can be cached per camera set).

    Only the R rays that meet the ROI are kept. rays: (R,) their indices among the target's
    P = H_t * W_t pixels (row-major). a, b: (n, R, 3): the ray point with parameter t projects
    in source i to the homogeneous pixel ``a[i] + t b[i]``. Ray r is sampled at
    ``first[r] + k step[r]`` for integer ``k < counts[r]`` (counts >= 1; in any order).
    pixels: P.
    """

    rays: Tensor
    a: Tensor
    b: Tensor
    first: Tensor
    step: Tensor
    counts: Tensor
    pixels: int
    job: Tensor | None = None  # (R,) int32: which job's maps each ray reads (shape_transfer_many)

    @property
    def nbytes(self) -> int:
        return sum(x.element_size() * x.numel() for x in self[:6])

    @classmethod
    def from_rays(cls, a: list[Tensor], b: list[Tensor], first: Tensor, step: Tensor, counts: Tensor,
                  hits: Tensor) -> "RayPlan":
        """Keep the rays with ``hits``; a[i], b[i]: (P, 3) per source, first/step/counts/hits: (P,)."""
        rays = torch.nonzero(hits).squeeze(1)
        # Sorted by sample count, so that chunks of consecutive rays pad little.
        rays = rays[torch.argsort(counts[rays], stable=True)]
        return cls(rays, torch.stack([x[rays] for x in a]), torch.stack([x[rays] for x in b]),
                   first[rays].contiguous(), step[rays].contiguous(), counts[rays].contiguous(),
                   int(hits.shape[0]))


class PlanCache:
    """Least-recently-used cache of :class:`RayPlan` by camera geometry, bounded in bytes.

    In training the same (target, sources) sets come back every few iterations; their plans
    (rays, ROI intervals, projections, sample counts) depend only on the cameras, the ROI, the
    dtype and the device, so they are built once. Keys hold the cameras' matrices bytewise: a
    camera that moves by one ulp is a new entry, never a stale hit.

    Thread-safe (``crossview check`` runs targets in threads; a worker may run threads too).
    The rule: every read or write of the entries, the byte count and the counters happens under
    ``self._lock``, and nothing is built under it. A miss marks its key as being built
    (``self._building``) and builds it with the lock released, so threads build different keys
    at once; a thread that misses a key another thread is building waits for that build and
    takes its plan (counted as a hit: the plan is built once, as in one thread; if that build
    raises, the waiter builds it itself). Without the lock, two threads missing one key both
    inserted it and counted its bytes twice (then every later insert was evicted at once, and
    eviction could pop an empty dict), and a hit's ``move_to_end`` raced another thread's
    eviction (tests/crossview/geometry/test_plan_cache_threads.py).
    """

    def __init__(self, max_bytes: int = 128 * 2**20, max_entries: int = 4096):
        self.max_bytes, self.max_entries = max_bytes, max_entries
        self._lock = threading.Lock()
        self._plans: OrderedDict = OrderedDict()
        self._building: dict = {}  # key -> _Build: keys being built, by which thread
        self._bytes = 0
        self.hits = self.misses = 0

    @staticmethod
    def key(method: str, target: Camera, sources: Sequence[Camera], lo, hi, dtype, device) -> tuple:
        return (method, camera_key(target), tuple(camera_key(c) for c in sources), bytes_of(lo), bytes_of(hi),
                dtype, str(device))

    def get(self, key, build) -> RayPlan:
        me = threading.get_ident()
        while True:
            with self._lock:
                plan = self._plans.get(key)
                if plan is not None:
                    self.hits += 1
                    self._plans.move_to_end(key)
                    return plan
                pending = self._building.get(key)
                if pending is None or pending.owner == me:  # nobody builds it (or a build re-enters)
                    self.misses += 1
                    mine = None
                    if pending is None:
                        mine = self._building[key] = _Build(me)
                    break
            pending.done.wait()  # another thread builds it: take its plan, or retry if it raised
            if pending.plan is not None:
                with self._lock:
                    self.hits += 1
                return pending.plan
        try:
            plan = build()
            size = _nbytes(plan)
        except BaseException:
            if mine is not None:
                with self._lock:
                    del self._building[key]
                mine.done.set()
            raise
        with self._lock:
            if key in self._plans:  # inserted meanwhile (by a re-entrant build): keep that one
                plan = self._plans[key]
            elif size <= self.max_bytes:
                self._plans[key] = plan
                self._bytes += size
                while self._bytes > self.max_bytes or len(self._plans) > self.max_entries:
                    _, old = self._plans.popitem(last=False)
                    self._bytes -= _nbytes(old)
            if mine is not None:
                del self._building[key]
                mine.plan = plan  # for the waiters, also when too large to keep
        if mine is not None:
            mine.done.set()
        return plan

    def clear(self) -> None:
        with self._lock:
            self._plans.clear()
            self._bytes = 0
            self.hits = self.misses = 0


class _Build:
    """A plan being built by thread ``owner``; ``done`` is set when the build ends (``plan``:
    what it built, None if it raised)."""

    def __init__(self, owner: int):
        self.owner, self.done, self.plan = owner, threading.Event(), None


def _nbytes(entry) -> int:
    if isinstance(entry, RayPlan):
        return entry.nbytes
    return sum(x.element_size() * x.numel() for x in entry)  # a tuple of tensors


# Both caches are shared by every thread of the process (crossview check's target threads, a
# worker's): use them only through PlanCache.get / clear, which take the cache's lock (see
# PlanCache); never touch _plans or _bytes from outside.
# Whole plans by (method, target, sources, ROI, dtype, device) (api.plan_for).
PLAN_CACHE = PlanCache()
# Pieces of direct plans (direct_plan): per target its ROI rays, per (target, source) projections.
PIECE_CACHE = PlanCache(max_bytes=256 * 2**20)


def camera_key(cam: Camera) -> tuple:
    """A camera's geometry, bytewise: one that moves by one ulp is another key."""
    return (cam.width, cam.height, np.asarray(cam.K, np.float64).tobytes(),
            np.asarray(cam.R, np.float64).tobytes(), np.asarray(cam.t, np.float64).tobytes())


def bytes_of(x) -> bytes:
    return np.asarray(x, np.float64).tobytes()


def combine_plans(plans: Sequence[RayPlan]) -> RayPlan:
    """One plan searching every job's rays; pixels are numbered job after job."""
    if len(plans) == 1:
        return plans[0]
    offsets = np.cumsum([0] + [plan.pixels for plan in plans[:-1]]).tolist()
    job = torch.cat([torch.full_like(plan.counts, j, dtype=torch.int32) for j, plan in enumerate(plans)])
    # Not sorted by count: best_samples_pruned sorts where it needs to, the compiled search does not.
    return RayPlan(rays=torch.cat([plan.rays + off for plan, off in zip(plans, offsets)]),
                   a=torch.cat([plan.a for plan in plans], 1), b=torch.cat([plan.b for plan in plans], 1),
                   first=torch.cat([plan.first for plan in plans]), step=torch.cat([plan.step for plan in plans]),
                   counts=torch.cat([plan.counts for plan in plans]), pixels=sum(plan.pixels for plan in plans),
                   job=job)


def select_rays(plan: RayPlan, wanted: Tensor) -> RayPlan:
    """The plan's rays whose target pixel is ``wanted`` ((pixels,) bool), in the plan's order.

    Each ray's search is its own, so the rays kept find the same winners as in the whole plan."""
    keep = wanted.to(plan.rays.device).index_select(0, plan.rays)
    if bool(keep.all()):
        return plan
    index = torch.nonzero(keep).squeeze(1)
    # index_select, not advanced indexing: about 4x faster on these (n, R, 3) arrays (measured ad hoc).
    return RayPlan(plan.rays.index_select(0, index), plan.a.index_select(1, index), plan.b.index_select(1, index),
                   plan.first.index_select(0, index), plan.step.index_select(0, index),
                   plan.counts.index_select(0, index), plan.pixels,
                   None if plan.job is None else plan.job.index_select(0, index))


def sorted_by_count(plan: RayPlan) -> tuple[RayPlan, Tensor | None]:
    """The plan with its rays sorted by sample count, and the permutation (None: it was sorted).

    The tensor search pads chunks of consecutive rays to the longest; the compiled search
    takes rays in any order, so plans are not kept sorted.
    """
    counts = plan.counts
    if counts.numel() < 2 or bool((counts[1:] >= counts[:-1]).all()):
        return plan, None
    order = torch.argsort(counts, stable=True)
    return RayPlan(plan.rays[order], plan.a[:, order], plan.b[:, order], plan.first[order], plan.step[order],
                   counts[order], plan.pixels, None if plan.job is None else plan.job[order]), order


# ------------------------------------------------------------------------------ sampling density
def source_speed(a: Tensor, b: Tensor, near: Tensor, far: Tensor, source: Camera) -> Tensor:
    """Bound on the pixel speed in ``source`` over the part of ``[near, far]`` it sees."""
    v_near, v_far = visible_interval(a, b, near, far, source.width, source.height)
    return max_pixel_speed(a, b, v_near, v_far)


def visible_interval(a: Tensor, b: Tensor, near: Tensor, far: Tensor, width: int, height: int):
    """Sub-interval of ``[near, far]`` where ``a + s b`` (homogeneous pixels) lies in the map.

    a, b: (P, 3) homogeneous projections of the ray's origin and direction in one source.
    The point is in front (depth > MIN_DEPTH) and within ``[-0.5, W-0.5] x [-0.5, H-0.5]``;
    with positive depth each bound is a linear inequality in s, so the set is an interval.
    """
    za, zb = a[:, 2], b[:, 2]
    near, far = clip_to_halfspace(near, far, za - MIN_DEPTH, zb)
    for k, size in ((0, width), (1, height)):
        near, far = clip_to_halfspace(near, far, a[:, k] + 0.5 * za, b[:, k] + 0.5 * zb)
        near, far = clip_to_halfspace(near, far, (size - 0.5) * za - a[:, k], (size - 0.5) * zb - b[:, k])
    return near, far


def clip_to_halfspace(near: Tensor, far: Tensor, alpha: Tensor, beta: Tensor) -> tuple[Tensor, Tensor]:
    """Shrink ``[near, far]`` to where ``alpha + beta s >= 0`` (elementwise, empty when infeasible)."""
    root = -alpha / torch.where(beta == 0, torch.ones_like(beta), beta)
    near = torch.where(beta > 0, torch.maximum(near, root), near)
    far = torch.where(beta < 0, torch.minimum(far, root), far)
    empty = (beta == 0) & (alpha < 0)
    far = torch.where(empty, torch.full_like(far, -math.inf), far)
    return near, far


def max_pixel_speed(a: Tensor, b: Tensor, near: Tensor, far: Tensor) -> Tensor:
    """Bound on ``|d x / d s|`` (pixels per unit s) of ``x(s) = dehomog(a + s b)`` on ``[near, far]``.

    ``d x / d s = (b_xy a_z - a_xy b_z) / z(s)^2`` with ``z(s) = a_z + s b_z`` linear and
    positive on the interval, so the bound is attained at the endpoint of smaller depth.
    Returns (P,), 0 where the interval is empty.
    """
    numer = torch.linalg.vector_norm(b[:, :2] * a[:, 2:] - a[:, :2] * b[:, 2:], dim=-1)
    z_min = torch.minimum(a[:, 2] + near * b[:, 2], a[:, 2] + far * b[:, 2]).clamp_min(MIN_DEPTH)
    speed = numer / z_min**2
    return torch.where(far >= near, speed, torch.zeros_like(speed))
