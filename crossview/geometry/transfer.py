"""Shape-belief transfer: the upper bound a set of source views puts on a target view.

For every target pixel ``x`` with ray ``L_x``, the transferred foreground belief is (paper
Eq. maxpool)

    P_t(x) = sup_{X in L_x, X in ROI}  prod_i  P_i(project_i(X)),

the probability of the ray's most likely point of the subject's volume. On binary masks it is
the visual hull seen from the target (Eq. sfs, :func:`crossview.geometry.hull.binary_hull`).

Two implementations share :func:`shape_transfer`'s signature:

``direct`` (this module)
    samples each ray inside the ROI at steps of at most ``MAX_STEP_PX`` (half a pixel) in every
    source and takes the max of the product of the conservatively sampled source beliefs (see
    below); an exact pruned search skips the segments that provably cannot hold the maximum.
``rectified`` (:mod:`crossview.geometry.transfer_rectified`)
    the paper's Eq. maxpool1: rectify (target, first source) so the ray's image in the first
    source is a row, run the max along the row's columns, find the other sources' positions as
    an exact 1D homography of the column.

Rules shared by both (DESIGN.md):

* A point whose projection falls outside a source's map (``u`` outside ``[-0.5, W - 0.5]``,
  ``v`` outside ``[-0.5, H - 0.5]``) or behind the source camera is *not carved* by that source:
  its factor is 1. No evidence is not evidence of background, so the result stays an upper
  bound on the target's true mask when the subject leaves some source views.
* Rays that miss the ROI (or meet it only behind the target camera) get 0.
* Pixel centers sit at integer coordinates. A map's value at a point is the largest of the
  four pixel centers around it (conservative interpolation, see :func:`sample_maps`): with
  exactly rendered binary masks, bilinear sampling leaves points just inside a silhouette's
  edge below 0.5 and breaks the upper bound.
* ``tolerance_px > 0`` max-pools every source map over a disc of that radius first, so a point
  that projects within ``tolerance_px`` of a foreground pixel keeps its belief: this absorbs
  calibration error (the paper's failure case on handheld social cameras) at the price of a
  looser bound.

Gradient. The max over a ray is found without autograd; the winning point is then evaluated
again with autograd on, so the backward pass costs one sample per pixel and source, whatever
the number of samples along the ray (the gradient of a max is the gradient at its argmax).
Peak memory of the search is bounded by ``max_memory_bytes`` by chunking the target pixels.

Speed (measured in docs/benchmarks.md). On the CPU the search is a compiled, vectorised loop
(:mod:`crossview.geometry.transfer_compiled`). Elsewhere (CUDA) it is tensor code that reads a
precomputed conservative table once per sample instead of four corners, and prunes exactly: a
coarse pass gives each ray a lower bound, a pyramid of max-pooled tables bounds every segment
between coarse samples from above, and only segments that could hold the (first) maximum are
sampled finely (:func:`best_samples_pruned`). Both equal :func:`best_samples_exhaustive`, the
reference. The sample positions (:class:`RayPlan`) depend only on the cameras and the ROI and
are cached (``PLAN_CACHE``; direct plans are composed from per-camera-pair pieces,
``PIECE_CACHE``); :func:`shape_transfer_many` runs several transfers as one search.
"""
from __future__ import annotations

import math
from collections import OrderedDict
from typing import NamedTuple, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from crossview.geometry.camera import Camera
from crossview.geometry.rig import ROI
from crossview.geometry.transfer_compiled import EXACT_INDEX_LIMIT, best_samples_compiled

DEFAULT_MAX_MEMORY_BYTES = 256 * 2**20
# Largest distance, in source pixels, between the projections of two consecutive samples.
MAX_STEP_PX = 0.5
# A point closer than this to a source's image plane (camera-frame z) counts as behind it.
MIN_DEPTH = 1e-9
METHODS = ("rectified", "direct")


# ------------------------------------------------------------------------------ public entry
def shape_transfer(
    target: Camera,
    sources: Sequence[Camera],
    source_probs: Tensor,
    roi,
    *,
    method: str = "rectified",
    tolerance_px: float = 0.0,
    max_memory_bytes: int = DEFAULT_MAX_MEMORY_BYTES,
) -> Tensor:
    """Transfer source foreground beliefs to the target view (paper Eq. maxpool / maxpool1).

    Args:
        target: the target camera (pinhole, already cropped to network resolution).
        sources: the n source cameras; source i's map lives in its own pixel grid.
        source_probs: (..., n, H, W) foreground probabilities in [0, 1], float32 or float64,
            on any device; H, W must equal every source camera's height, width.
        roi: ``(min_xyz, max_xyz)`` or :class:`ROI`, the world box holding the subject.
        method: ``"rectified"`` (paper's Eq. maxpool1) or ``"direct"`` (ray sampling).
        tolerance_px: radius in source pixels of a max-pool applied to each source map first,
            absorbing calibration error; 0 disables it.
        max_memory_bytes: cap on the working memory of the search along rays.

    Returns:
        (..., H_t, W_t) transferred beliefs, same dtype and device as ``source_probs``,
        differentiable with respect to it. Rays that miss the ROI are 0.

    Raises:
        ValueError naming the bad argument (``sources``, ``source_probs``, ``roi``, ...).
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    probs, lead = check_transfer_inputs(target, sources, source_probs, tolerance_px, max_memory_bytes)
    lo, hi = roi_bounds(roi)
    probs = dilate_maps(probs, tolerance_px)
    if method == "direct":
        out = transfer_direct(target, sources, probs, lo, hi, max_memory_bytes)
    else:
        from crossview.geometry.transfer_rectified import transfer_rectified

        out = transfer_rectified(target, sources, probs, lo, hi, max_memory_bytes)
    return out.reshape(*lead, target.height, target.width)


def shape_transfer_many(
    jobs: Sequence[tuple[Camera, Sequence[Camera], Tensor]],
    roi,
    *,
    method: str = "rectified",
    tolerance_px: float = 0.0,
    max_memory_bytes: int = DEFAULT_MAX_MEMORY_BYTES,
) -> list[Tensor]:
    """Several transfers in one search: ``[shape_transfer(t, s, p, roi, ...) for t, s, p in jobs]``.

    jobs: ``(target, sources, source_probs)`` triples, every ``source_probs`` of the same shape
        (..., n, H, W), dtype and device (targets may differ in size). In training the 9
        transfers of an iteration's triplets are such a set: searching their rays together pays
        the per-call cost of the search once instead of 9 times.
    Returns one tensor per job, each exactly what :func:`shape_transfer` returns for it (the
    same samples win), differentiable with respect to its ``source_probs``.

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
    B, n, H, W = maps[0].shape
    maps = torch.stack(maps, 1).reshape(B, len(jobs) * n, H, W)
    if method == "direct" and use_compiled_search(maps):
        plan = combined_direct_plan_cpu([(job[0], list(job[1])) for job in jobs], lo, hi, maps.dtype)
    else:
        plan = combine_plans([plan_for(method, target, list(sources), lo, hi, maps.dtype, maps.device)
                              for target, sources, _ in jobs])
    out = search_rays(maps, plan, max_memory_bytes)
    sizes = [job[0].height * job[0].width for job in jobs]
    return [part.reshape(shape) for part, shape in zip(out.split(sizes, dim=1), leads)]


def combine_plans(plans: Sequence["RayPlan"]) -> "RayPlan":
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


# ------------------------------------------------------------------------------ input checks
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


# ------------------------------------------------------------------------------ shared helpers
def dilate_maps(probs: Tensor, radius_px: float) -> Tensor:
    """Max-pool (B, n, H, W) maps over a disc of ``radius_px`` pixels (identity for 0).

    Differentiable (the gradient goes to each window's maximum). Pixels beyond the border do
    not take part. The disc is a stack of centred rows: the horizontal maxima of growing
    half-width are built incrementally (two maxima per pixel of width), then each row of the
    disc is one of them shifted vertically, so a radius of 3 costs 12 elementwise maxima
    instead of one per offset (28), and the backward pass has as many fewer to undo.
    """
    r = int(math.floor(radius_px))
    if r < 1:
        return probs
    H, W = probs.shape[-2:]
    padded = F.pad(probs, (r, r, r, r), value=-math.inf)  # (..., H + 2r, W + 2r)
    # across[w][..., y, x] = max of padded[..., y, x - w .. x + w], for the W output columns.
    across = [padded[..., r:r + W]]
    for w in range(1, r + 1):
        across.append(torch.maximum(across[-1], torch.maximum(padded[..., r - w:r - w + W],
                                                              padded[..., r + w:r + w + W])))
    out = None
    for dy in range(-r, r + 1):
        half = 0  # the largest dx with dx^2 + dy^2 <= radius^2
        while (half + 1) ** 2 + dy * dy <= radius_px * radius_px:
            half += 1
        row = across[half][..., r + dy:r + dy + H, :]
        out = row if out is None else torch.maximum(out, row)
    return out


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


def clip_to_halfspace(near: Tensor, far: Tensor, alpha: Tensor, beta: Tensor) -> tuple[Tensor, Tensor]:
    """Shrink ``[near, far]`` to where ``alpha + beta s >= 0`` (elementwise, empty when infeasible)."""
    root = -alpha / torch.where(beta == 0, torch.ones_like(beta), beta)
    near = torch.where(beta > 0, torch.maximum(near, root), near)
    far = torch.where(beta < 0, torch.minimum(far, root), far)
    empty = (beta == 0) & (alpha < 0)
    far = torch.where(empty, torch.full_like(far, -math.inf), far)
    return near, far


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


def projection_tensors(cam: Camera, dtype, device) -> Tensor:
    """3x4 projection matrix of ``cam`` as a tensor."""
    return torch.as_tensor(cam.P, dtype=dtype, device=device)


def plan_chunks(counts: Tensor, bytes_per_sample: int, max_memory_bytes: int) -> list[tuple[Tensor, int]]:
    """Group rays into chunks of (indices, samples per ray) whose work arrays fit the cap.

    Rays are sorted by sample count so each chunk pads few rays to its longest one.
    """
    order = torch.argsort(counts)
    sorted_counts = counts[order].tolist()
    chunks, start = [], 0
    budget = max(1, int(max_memory_bytes // max(1, bytes_per_sample)))
    while start < len(sorted_counts):
        # Grow the chunk while (rays x longest ray) fits the budget; at least one ray.
        end = start + 1
        while end < len(sorted_counts) and (end + 1 - start) * sorted_counts[end] <= budget:
            end += 1
        chunks.append((order[start:end], int(sorted_counts[end - 1])))
        start = end
    return chunks


# ------------------------------------------------------------------------------ ray plans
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
    """

    def __init__(self, max_bytes: int = 128 * 2**20, max_entries: int = 4096):
        self.max_bytes, self.max_entries = max_bytes, max_entries
        self._plans: OrderedDict = OrderedDict()
        self._bytes = 0
        self.hits = self.misses = 0

    @staticmethod
    def key(method: str, target: Camera, sources: Sequence[Camera], lo, hi, dtype, device) -> tuple:
        return (method, camera_key(target), tuple(camera_key(c) for c in sources), bytes_of(lo), bytes_of(hi),
                dtype, str(device))

    def get(self, key, build) -> RayPlan:
        plan = self._plans.get(key)
        if plan is not None:
            self.hits += 1
            self._plans.move_to_end(key)
            return plan
        self.misses += 1
        plan = build()
        size = _nbytes(plan)
        if size <= self.max_bytes:
            self._plans[key] = plan
            self._bytes += size
            while self._bytes > self.max_bytes or len(self._plans) > self.max_entries:
                _, old = self._plans.popitem(last=False)
                self._bytes -= _nbytes(old)
        return plan

    def clear(self) -> None:
        self._plans.clear()
        self._bytes = 0
        self.hits = self.misses = 0


def _nbytes(entry) -> int:
    if isinstance(entry, RayPlan):
        return entry.nbytes
    return sum(x.element_size() * x.numel() for x in entry)  # a tuple of tensors


PLAN_CACHE = PlanCache()
# Pieces of direct plans (direct_plan): per target its ROI rays, per (target, source) projections.
PIECE_CACHE = PlanCache(max_bytes=256 * 2**20)


def camera_key(cam: Camera) -> tuple:
    """A camera's geometry, bytewise: one that moves by one ulp is another key."""
    return (cam.width, cam.height, np.asarray(cam.K, np.float64).tobytes(),
            np.asarray(cam.R, np.float64).tobytes(), np.asarray(cam.t, np.float64).tobytes())


def bytes_of(x) -> bytes:
    return np.asarray(x, np.float64).tobytes()


# ------------------------------------------------------------------------------ direct method
def transfer_direct(target: Camera, sources: Sequence[Camera], probs: Tensor, lo, hi,
                    max_memory_bytes: int) -> Tensor:
    """Eq. maxpool by sampling each target ray. probs (B, n, H, W) -> (B, H_t * W_t).

    lo, hi: ROI corners (3,) numpy. The plan (:func:`direct_plan`) is cached per camera set.
    """
    return search_rays(probs, plan_for("direct", target, sources, lo, hi, probs.dtype, probs.device),
                       max_memory_bytes)


def plan_for(method: str, target: Camera, sources: Sequence[Camera], lo, hi, dtype, device) -> RayPlan:
    """The cached :class:`RayPlan` of one transfer by ``method`` (rectified falls back to direct)."""
    if method == "direct":
        def build() -> RayPlan:
            return direct_plan(target, sources, lo, hi, dtype, device)
    else:
        from crossview.geometry.transfer_rectified import rectified_plan

        def build() -> RayPlan:
            plan = rectified_plan(target, sources, lo, hi, dtype, device)
            return plan if plan is not None else direct_plan(target, sources, lo, hi, dtype, device)
    return PLAN_CACHE.get(PLAN_CACHE.key(method, target, sources, lo, hi, dtype, device), build)


def direct_plan(target: Camera, sources: Sequence[Camera], lo, hi, dtype, device) -> RayPlan:
    """Sample positions of the ``direct`` method.

    Samples are uniform in the target depth s on the ray's ROI interval, with a count per ray
    chosen from :func:`max_pixel_speed` so that consecutive samples project at most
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


def combined_direct_plan_cpu(jobs: Sequence[tuple[Camera, Sequence[Camera]]], lo, hi, dtype) -> RayPlan:
    """``combine_plans([direct_plan(t, s, ...) for t, s in jobs])`` on the CPU, bitwise, in numpy.

    The training step's 9 transfers each need a plan; composing them with tensor operations
    cost ~0.2 ms each plus ~1 ms to concatenate (eager PyTorch pays microseconds per call),
    numpy's elementwise float32 arithmetic is the same IEEE arithmetic at a fraction of the
    overhead (tests compare the two field by field).
    """
    np_float = np.float32 if dtype == torch.float32 else np.float64
    parts = [direct_pieces(target, sources, lo, hi, dtype, "cpu") for target, sources in jobs]
    n = len(parts[0][1])
    sizes = [roi_rays[0].shape[0] for roi_rays, _ in parts]
    total = sum(sizes)
    # Filled in place, job after job (no per-job stacking and concatenating).
    rays = np.empty(total, np.int64)
    a, b = np.empty((n, total, 3), np_float), np.empty((n, total, 3), np_float)
    first, step = np.empty(total, np_float), np.empty(total, np_float)
    counts = np.empty(total, np.int64)
    job = np.repeat(np.arange(len(jobs), dtype=np.int32), sizes)
    start, offset = 0, 0
    for (target, _), (roi_rays, pieces), size in zip(jobs, parts, sizes):
        if len(pieces) != n:
            raise ValueError(f"jobs: every job needs {n} sources like jobs[0], got {len(pieces)}")
        end = start + size
        near, far = roi_rays[1].numpy(), roi_rays[2].numpy()
        speed = pieces[0][2].numpy()
        for i, piece in enumerate(pieces):
            a[i, start:end], b[i, start:end] = piece[0].numpy(), piece[1].numpy()
            if i:
                speed = np.maximum(speed, piece[2].numpy())
        length = far - near
        count = np.maximum(np.ceil(length * speed / np_float(MAX_STEP_PX)).astype(np.int64), 0) + 1
        many = count > 1
        step[start:end] = np.where(many, length / np.maximum(count - 1, 1).astype(np_float), np_float(0))
        first[start:end] = np.where(many, near, (near + far) / np_float(2))
        counts[start:end] = count
        rays[start:end] = roi_rays[0].numpy() + offset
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


def source_speed(a: Tensor, b: Tensor, near: Tensor, far: Tensor, source: Camera) -> Tensor:
    """Bound on the pixel speed in ``source`` over the part of ``[near, far]`` it sees."""
    v_near, v_far = visible_interval(a, b, near, far, source.width, source.height)
    return max_pixel_speed(a, b, v_near, v_far)


# ------------------------------------------------------------------------------ the search
def search_rays(probs: Tensor, plan: RayPlan, max_memory_bytes: int, *, exhaustive: bool = False) -> Tensor:
    """Max over samples of the product of source beliefs, per ray (the core of Eq. maxpool).

    probs: (B, n, H, W); plan: where to sample (:class:`RayPlan`). Returns (B, P),
    differentiable w.r.t. probs; rays outside the plan (missing the ROI) get 0.

    The search for each ray's winning sample runs without autograd (:func:`best_samples_pruned`,
    or the brute-force :func:`best_samples_exhaustive`, which gives the same winner); the
    winning parameter is then evaluated again with autograd, so the backward pass touches one
    point per ray and source (the gradient of a max is the gradient at its argmax).
    """
    # Which of exactly tied samples wins matters only to the gradient.
    ties = probs.requires_grad and torch.is_grad_enabled()
    if exhaustive and plan.job is not None:
        raise ValueError("exhaustive: the reference search takes single-job plans")
    if use_compiled_search(probs) and not exhaustive:
        with torch.no_grad():
            _, corners, inside = best_samples_compiled(probs.detach(), plan)
        out = probs.new_zeros(probs.shape[0], plan.pixels)
        return out.index_copy(1, plan.rays, value_at_corners(probs, corners, inside))
    with torch.no_grad():
        if exhaustive:
            best_k = best_samples_exhaustive(probs.detach(), plan, max_memory_bytes)  # (B, R)
        else:
            best_k = best_samples_pruned(probs.detach(), plan, max_memory_bytes, ties=ties)
    best_t = plan.first + plan.step * best_k.to(plan.first.dtype)
    if exhaustive:  # the reference: sample_maps, one source at a time
        value = None
        for i in range(probs.shape[1]):
            uv = dehomogenize(plan.a[i][None] + best_t[..., None] * plan.b[i][None])  # (B, R, 2)
            factor = sample_maps(probs[:, i], uv)
            value = factor if value is None else value * factor
    else:
        value = winners_value(probs, plan, best_t)
    out = value.new_zeros(probs.shape[0], plan.pixels)
    return out.index_copy(1, plan.rays, value)


# "auto": the compiled search (crossview.geometry.transfer_compiled) for CPU tensors, the tensor
# search (best_samples_pruned) elsewhere; "tensor" forces the latter (tests compare the two).
SEARCH = "auto"


def use_compiled_search(probs: Tensor) -> bool:
    """The compiled search for CPU maps whose table its float indices address exactly."""
    if SEARCH != "auto" or probs.device.type != "cpu":
        return False
    _, maps, H, W = probs.shape
    return maps * (H + 1) * (W + 1) + 1 < EXACT_INDEX_LIMIT[probs.dtype]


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


def value_at_corners(probs: Tensor, corners: Tensor, inside: Tensor) -> Tensor:
    """The winners' values with autograd, from their corners (4, n, B, R) and inside (n, B, R).

    The arithmetic of :func:`winners_value` (maximum of the corners in the same order, factor 1
    outside a map, product in source order), so values and gradients are the same.
    """
    # index_select, not indexing: many rays share a winning pixel, and indexing's backward
    # (index_put_ accumulating) sums in thread order on a multi-threaded CPU, so the same spec
    # trained to different models; index_select's backward sums in index order.
    c = probs.reshape(-1).index_select(0, corners.reshape(-1)).reshape(corners.shape)
    values = torch.maximum(torch.maximum(torch.maximum(c[0], c[1]), c[2]), c[3])
    factors = torch.where(inside, values, torch.ones_like(values))
    value = factors[0]
    for i in range(1, factors.shape[0]):
        value = value * factors[i]
    return value


def winners_value(probs: Tensor, plan: RayPlan, best_t: Tensor) -> Tensor:
    """Product over sources of :func:`sample_maps` at the winners, all sources in one read.

    probs (B, n, H, W), best_t (B, R) -> (B, R), with autograd. Same arithmetic as the
    reference (per source ``sample_maps``), including the order of the 2x2 corners' maximum, so
    that where corners tie the gradient is split the same way.
    """
    B, maps_per_item, H, W = probs.shape
    n = plan.a.shape[0]
    x = plan.a[:, None] + best_t[None, ..., None] * plan.b[:, None]  # (n, B, R, 3)
    uv = dehomogenize(x)
    inside = ((uv >= -0.5) & (uv <= uv.new_tensor([W - 0.5, H - 0.5]))).all(-1)  # NaN: behind
    corner = torch.floor(torch.where(inside[..., None], uv, torch.zeros_like(uv))).long()
    u0, v0 = corner[..., 0], corner[..., 1]
    # Offsets of map (b, job, i) in probs flattened: (b * jobs * n + job * n + i) * H * W.
    job = 0 if plan.job is None else plan.job.long()[None, None, :] * n
    base = (torch.arange(B, device=probs.device)[None, :, None] * maps_per_item + job
            + torch.arange(n, device=probs.device)[:, None, None]) * (H * W)
    index = torch.stack([(v0 + dv).clamp(0, H - 1) * W + (u0 + du).clamp(0, W - 1) + base
                         for du in (0, 1) for dv in (0, 1)])  # (4, n, B, R), sample_maps' order
    corners = probs.reshape(-1).index_select(0, index.reshape(-1)).reshape(index.shape)
    values = torch.maximum(torch.maximum(torch.maximum(corners[0], corners[1]), corners[2]), corners[3])
    factors = torch.where(inside, values, torch.ones_like(values))
    value = factors[0]
    for i in range(1, n):
        value = value * factors[i]
    return value


def best_samples_exhaustive(maps: Tensor, plan: RayPlan, max_memory_bytes: int) -> Tensor:
    """Reference search: every sample of every ray, 4-corner :func:`sample_maps`. (B, R) int64.

    Returns each ray's winning sample index k (the first one, where several tie).
    """
    B, n = maps.shape[:2]
    first, step, counts = plan.first, plan.step, plan.counts
    itemsize = maps.element_size()
    bytes_per_sample = 2 * (itemsize * (1 + n * (5 + 2 * B) + B) + 8 * 4)
    best_k = torch.zeros(B, counts.shape[0], dtype=torch.long, device=maps.device)
    for idx, samples in plan_chunks(counts, bytes_per_sample, max_memory_bytes):
        k = torch.arange(samples, device=maps.device, dtype=first.dtype)
        # Padding repeats a ray's last sample, which never wins over its first occurrence.
        k = torch.minimum(k, (counts[idx] - 1).to(first.dtype)[:, None])
        t = first[idx, None] + step[idx, None] * k  # (R, S)
        product = None
        for i in range(n):
            uv = dehomogenize(plan.a[i][idx, None, :] + t[..., None] * plan.b[i][idx, None, :])
            values = sample_maps(maps[:, i], uv.reshape(-1, 2)).reshape(B, *t.shape)
            product = values if product is None else product * values
        best_k[:, idx] = product.argmax(dim=-1)  # first maximum
    return best_k


# Spacing, in samples, of the coarse pass of the pruned search (measured in docs/benchmarks.md).
COARSE_SPACING = 8
# Levels of the bound pyramid: level l holds the max of the conservative table over windows of
# 2**l x 2**l entries. A coarse segment spans at most COARSE_SPACING * MAX_STEP_PX = 4 pixels
# in each source that sees it, a box of at most 6 entries a side; levels 0..4 serve up to 16.
BOUND_LEVELS = 5
# A segment's box must lie this far (pixels) inside a source's map, and its depth clear of the
# camera plane, for the map to bound it: it absorbs the rounding of the samples' projections.
BOUND_MARGIN_PX = 1e-2


def lookup_tables(maps: Tensor) -> Tensor:
    """Per-source value and bound tables, flattened into one row per batch item.

    maps: (B, n, H, W) -> (B, n * L * (H+1) * (W+1) + 1), L = BOUND_LEVELS, laid out as
    [source][level][row][column], then a final 1 (the no-evidence value).

    Level 0 is the conservative table: entry ``[floor(v) + 1, floor(u) + 1]`` is the largest of
    the 2x2 pixel centers around ``(u, v)`` with the index clamping of :func:`sample_maps`
    (edge-replicated), so one read replaces four. Level l holds the max of level 0 over the
    window of 2**l x 2**l entries whose top-left entry it indexes (entries beyond the table do
    not count).
    """
    B, n, H, W = maps.shape
    cells = (H + 1) * (W + 1)
    flat = maps.new_empty(B, n * BOUND_LEVELS * cells + 1)
    flat[:, -1] = 1.0
    levels = flat[:, :-1].view(B, n, BOUND_LEVELS, H + 1, W + 1)
    levels[:, :, 0] = conservative_level0(maps)
    for level in range(1, BOUND_LEVELS):
        half = 2 ** (level - 1)
        prev, cur = levels[:, :, level - 1], levels[:, :, level]
        cur.copy_(prev)
        if half <= H:  # y: max with the entry `half` rows below, where there is one
            torch.maximum(prev[..., :-half, :], prev[..., half:, :], out=cur[..., :-half, :])
        if half <= W:
            cur[..., :-half] = torch.maximum(cur[..., :-half], cur[..., half:])
    return flat


def conservative_level0(maps: Tensor) -> Tensor:
    """(B, n, H, W) -> (B, n, H+1, W+1): entry [y, x] is the max of maps[y-1..y, x-1..x], edge-replicated.

    Read at ``[floor(v) + 1, floor(u) + 1]`` it is the conservative value at (u, v) (the largest
    of the four pixel centers around it, with :func:`sample_maps`' index clamping).
    """
    padded = F.pad(maps, (1, 1, 1, 1), mode="replicate")  # (B, n, H+2, W+2)
    rows = torch.maximum(padded[..., :-1, :], padded[..., 1:, :])
    return torch.maximum(rows[..., :-1], rows[..., 1:])


def pixel_positions(x: Tensor, H: int, W: int) -> tuple[Tensor, Tensor]:
    """Homogeneous pixels x (n, ..., 3) -> positions uv (n, ..., 2) and ``inside`` (n, ...).

    ``inside``: in front of the source (depth > MIN_DEPTH) and within ``[-0.5, W-0.5] x
    [-0.5, H-0.5]``, the rule of :func:`sample_maps`. In front, ``uv = x / z`` is the same
    division as :func:`dehomogenize`'s; behind, uv is junk (inf/NaN) and ``inside`` False.
    """
    z = x[..., 2]
    uv = x[..., :2] / z[..., None]
    limit = x.new_tensor([W - 0.5, H - 0.5])
    inside = (z > MIN_DEPTH) & ((uv >= -0.5) & (uv <= limit)).all(-1)
    return uv, inside


def value_index(uv: Tensor, inside: Tensor, H: int, W: int, sentinel: int, offset=0) -> Tensor:
    """Index into :func:`lookup_tables` of the level-0 entry read at uv (n, ..., 2): (n, ...) int32.

    Entry ``[floor(v) + 1, floor(u) + 1]`` of the source's level 0; points not ``inside`` read
    the sentinel 1. offset: added to every non-sentinel index (a job's block, see
    :func:`shape_transfer_many`).
    """
    uv = exact_cells(uv, H, W)
    cell = (torch.floor(uv) * uv.new_tensor([1.0, W + 1.0])).sum(-1)
    cell = torch.where(inside, cell, torch.zeros_like(cell)).to(torch.int32)
    base = source_bases(uv.shape[0], cell.ndim, H, W, uv.device) + (W + 2)
    return torch.where(inside, cell + base + offset, torch.full_like(cell, sentinel))


def exact_cells(uv: Tensor, H: int, W: int) -> Tensor:
    """uv in a dtype whose integers are exact up to a source's table size (float64 if needed)."""
    if uv.dtype == torch.float32 and BOUND_LEVELS * (H + 1) * (W + 1) >= 2**24:
        return uv.double()
    return uv


def source_bases(n: int, ndim: int, H: int, W: int, device) -> Tensor:
    """(n, 1, ..., 1) offsets of each source's block in :func:`lookup_tables`."""
    base = torch.arange(n, dtype=torch.int32, device=device) * (BOUND_LEVELS * (H + 1) * (W + 1))
    return base.reshape(n, *([1] * (ndim - 1)))


def clear_of_border(x: Tensor, uv: Tensor, H: int, W: int) -> Tensor:
    """(n, ...) points clearly in front of the source and inside its map, by BOUND_MARGIN_PX.

    The margins absorb the rounding of the samples' projections: where both ends of a segment
    are clear, every sample between them is inside (:func:`bound_index`).
    """
    eps = torch.finfo(x.dtype).eps
    m = BOUND_MARGIN_PX
    # Rounding of z = a_z + t b_z is a few ulps of its terms' size; demand a clear margin.
    front = x[..., 2] > MIN_DEPTH + 64 * eps * x.abs().amax(-1)
    return front & ((uv >= -0.5 + m) & (uv <= uv.new_tensor([W - 0.5 - m, H - 0.5 - m]))).all(-1)


def bound_index(uv0: Tensor, uv1: Tensor, ok: Tensor, H: int, W: int, sentinel: int, offset=0) -> Tensor:
    """Index into :func:`lookup_tables` of an entry that bounds every sample between two samples.

    uv0, uv1: (n, ..., 2) positions of the two coarse samples that end each segment; ok: both
    are :func:`clear_of_border`. Returns (n, ...) int32. Between the two, the samples' points
    lie on a 3D segment; both ends in front of the source, so is the whole segment, and its
    image is the 2D segment between the ends' images, whose cells lie in the box of the ends'
    cells (widened by BOUND_MARGIN_PX for rounding). With the ends inside the map by that
    margin, so is the segment; the window of the first level at least as wide as the box,
    anchored at its top-left entry, covers it, and its entry bounds every sample's value.
    Where not ok, some sample may be outside the map, worth 1: the sentinel.
    """
    m = BOUND_MARGIN_PX
    uv0, uv1 = exact_cells(uv0, H, W), exact_cells(uv1, H, W)
    c0 = torch.floor(torch.minimum(uv0, uv1) - m)  # (n, ..., 2) box's first entry - 1 (column, row)
    side = (torch.floor(torch.maximum(uv0, uv1) + m) - c0).amax(-1) + 1
    level = torch.zeros_like(side)
    for l in range(BOUND_LEVELS - 1):
        level += side > 2**l
    ok = ok & (side <= 2 ** (BOUND_LEVELS - 1))
    cell = level * ((H + 1) * (W + 1)) + (c0 * c0.new_tensor([1.0, W + 1.0])).sum(-1)
    cell = torch.where(ok, cell, torch.zeros_like(cell)).to(torch.int32)
    base = source_bases(uv0.shape[0], cell.ndim, H, W, uv0.device) + (W + 2)
    return torch.where(ok, cell + base + offset, torch.full_like(cell, sentinel))


def product_of_reads(table: Tensor, index: Tensor) -> Tensor:
    """table (B, T), index (n, ...) -> (B, ...): prod over sources of the entries read, in source order."""
    values = table.index_select(1, index.reshape(-1)).reshape(table.shape[0], *index.shape)
    product = values[:, 0]
    for i in range(1, index.shape[0]):
        product = product * values[:, i]
    return product


def sample_points(plan: RayPlan, rays: Tensor, k: Tensor) -> Tensor:
    """Homogeneous pixels (n, R, S, 3) of samples k (R, S) of the plan's rays ``rays`` (R,).

    Computed exactly as :func:`best_samples_exhaustive` and :func:`search_rays` do
    (``t = first + step k``, then ``a + t b``), so the values, hence the winners, are bitwise
    those of the reference.
    """
    t = plan.first.index_select(0, rays)[:, None] + plan.step.index_select(0, rays)[:, None] * k.to(plan.first.dtype)
    return plan.a.index_select(1, rays)[:, :, None, :] + t[None, ..., None] * plan.b.index_select(1, rays)[:, :, None, :]


def first_max(values: Tensor, k: Tensor) -> tuple[Tensor, Tensor]:
    """Max over the last dim of values (B, R, S) and the smallest k (R, S) attaining it: (B, R) each."""
    best = values.amax(-1)
    big = torch.iinfo(k.dtype).max
    return best, torch.where(values == best[..., None], k, torch.full_like(k, big)).amin(-1)


def best_samples_pruned(maps: Tensor, plan: RayPlan, max_memory_bytes: int, *, ties: bool = True,
                        stats: dict | None = None) -> Tensor:
    """Each ray's winning sample index (B, R), equal to :func:`best_samples_exhaustive`'s.

    Two passes over each chunk of rays (rays sorted by sample count, padded to the longest):

    1. Coarse: the samples k = 0, G, 2G, ... and the last one (G = COARSE_SPACING), evaluated
       exactly. Their best value LB is a lower bound of the ray's max, reached first at the
       coarse sample k_win. Between consecutive coarse samples lies a segment of at most G - 1
       interior samples; the pyramid of :func:`lookup_tables` gives, per source, an upper bound
       of their values (:func:`bound_index`), and the product of the bounds, UB, bounds every
       interior sample's product (a product of nonnegative factors is monotone in each, in
       floating point too).
    2. Fine: every interior sample of the segments with UB > LB, or UB == LB and starting
       before k_win, is evaluated exactly.

    Why this is exact. The reference returns the first sample of largest value. A sample left
    out lies in a segment with UB < LB (its value is below LB <= the max: it cannot win) or
    UB == LB starting at or after k_win (its value is at most LB, and k_win, evaluated and
    earlier, has LB: it cannot be the FIRST max). So the first max over the evaluated samples
    is the first max over all. Values are computed with the reference's arithmetic
    (:func:`sample_points`; one read of the conservative table equals the max of the four
    corners), so they are bitwise equal. Rays whose bounds all fall below LB (e.g. far from
    every silhouette, where UB = LB = 0 and k_win = 0) cost only their coarse samples.

    ties=False drops the second clause: the winner's VALUE is still the max, but among exactly
    tied samples it may be another than the first. Only for callers that take no gradient
    (the gradient is the only thing that depends on which tied sample wins).

    stats: if a dict, receives the numbers of sample values the reference reads (``samples``:
    rays' samples x batch) and this search reads in each pass (``coarse_samples``,
    ``fine_samples``, padding included).
    """
    ordered, order = sorted_by_count(plan)
    if order is not None:
        best_sorted = best_samples_pruned(maps, ordered, max_memory_bytes, ties=ties, stats=stats)
        return torch.empty_like(best_sorted).index_copy_(1, order, best_sorted)
    B, _, H, W = maps.shape
    n = plan.a.shape[0]  # maps holds n maps per job: (B, jobs * n, H, W)
    device, G = maps.device, COARSE_SPACING
    table = lookup_tables(maps)
    job_block = n * BOUND_LEVELS * (H + 1) * (W + 1)
    sentinel = table.shape[1] - 1
    counts = plan.counts
    best_k = torch.zeros(B, counts.shape[0], dtype=torch.long, device=device)
    itemsize = maps.element_size()
    # Per sample at worst (every segment refined): t, k, per source 3 homogeneous coordinates
    # + 2 uv + index, B values and the product; x2 for temporaries.
    bytes_per_sample = 2 * (itemsize * (2 + n * (5 + B) + B) + 4 * n + 8 * 2)
    inner = torch.arange(1, G, device=device)
    if stats is not None:
        stats.update(samples=B * int(counts.sum()), coarse_samples=0, fine_samples=0)
    for start, end in sorted_chunks(counts, bytes_per_sample, max_memory_bytes):
        rays = torch.arange(start, end, device=device)
        c = counts[start:end, None]
        offset = 0 if plan.job is None else (plan.job[start:end] * job_block)[:, None]  # (R, 1)
        # ---- coarse samples: k = min(q G, c - 1); padding repeats the last one ------------------
        M = (int(counts[end - 1]) + G - 2) // G + 1  # counts are sorted: the last ray is longest
        k = torch.minimum(torch.arange(M, device=device) * G, c - 1)  # (R, M)
        x = sample_points(plan, rays, k)  # (n, R, M, 3)
        uv, inside = pixel_positions(x, H, W)
        lower, k_win = first_max(product_of_reads(table, value_index(uv, inside, H, W, sentinel, offset)), k)
        if stats is not None:
            stats["coarse_samples"] += B * k.numel()
        if M == 1:
            best_k[:, start:end] = k_win
            continue
        # ---- bounds of the segments between consecutive coarse samples -----------------------
        clear = clear_of_border(x, uv, H, W)
        ok = clear[..., :-1] & clear[..., 1:]
        bound = bound_index(uv[:, :, :-1], uv[:, :, 1:], ok, H, W, sentinel, offset)
        product = product_of_reads(table, bound)  # (B, R, M-1)
        k0, k1 = k[:, :-1], k[:, 1:]
        need = product > lower[..., None]
        if ties:
            need |= (product == lower[..., None]) & (k0 < k_win[..., None])
        need &= k1 - k0 > 1  # padding repeats the last sample: no interior
        cand = torch.nonzero(need.reshape(-1)).squeeze(1)  # over (B, R, M-1)
        if cand.numel() == 0:
            best_k[:, start:end] = k_win
            continue
        # ---- exact values of the kept segments' interior samples ----------------------------------
        R = end - start
        row = torch.div(cand, M - 1, rounding_mode="floor")  # b * R + ray
        seg = cand - row * (M - 1)
        ray = row - torch.div(row, R, rounding_mode="floor") * R
        at = ray * M + seg
        kk = torch.minimum(k.reshape(-1)[at, None] + inner, k.reshape(-1)[at + 1, None] - 1)  # (C, G-1)
        xf = sample_points(plan, rays[ray], kk)  # (n, C, G-1, 3)
        if stats is not None:
            stats["fine_samples"] += kk.numel()
        # Each candidate reads its own batch item's block of the table.
        fine_offset = 0 if plan.job is None else (plan.job[start:end][ray] * job_block)[:, None]
        index = value_index(*pixel_positions(xf, H, W), H, W, sentinel, fine_offset)
        batch = torch.div(row, R, rounding_mode="floor").to(torch.int32)
        index = index + (batch * table.shape[1])[None, :, None]
        fine, k_fine = first_max(product_of_reads(table.reshape(1, -1), index), kk)  # (1, C)
        best = lower.reshape(-1).scatter_reduce(0, row, fine[0], "amax").reshape(B, R)
        big = torch.iinfo(torch.long).max
        k_best = torch.where(lower == best, k_win, torch.full_like(k_win, big)).reshape(-1)
        k_best = k_best.scatter_reduce(0, row, torch.where(fine[0] == best.reshape(-1)[row], k_fine[0],
                                                           torch.full_like(k_fine[0], big)), "amin")
        best_k[:, start:end] = k_best.reshape(B, R)
    return best_k


# Rays are searched in up to this many groups of similar length (they are padded to the
# group's longest): more groups pad less but cost more calls.
LENGTH_GROUPS = 4


def sorted_chunks(counts: Tensor, bytes_per_sample: int, max_memory_bytes: int) -> list[tuple[int, int]]:
    """Ranges [start, end) of rays (sorted by count) to search together.

    Groups of similar length (LENGTH_GROUPS quarters of the longest count), each split further
    so that its padded work (rays x longest) fits the memory cap.
    """
    R = counts.shape[0]
    if R == 0:
        return []
    longest = int(counts[-1])
    # Small searches are dominated by the per-call cost: one group per ~32k padded samples.
    groups = max(1, min(LENGTH_GROUPS, R * longest // 2**15))
    cuts = [longest * g // groups for g in range(1, groups)]
    bounds = torch.searchsorted(counts, counts.new_tensor(cuts), right=True).tolist()
    budget = max(1, int(max_memory_bytes // max(1, bytes_per_sample)))
    chunks, start = [], 0
    for group_end in sorted(set(bounds + [R])):
        while start < group_end:
            end = group_end
            if (end - start) * int(counts[end - 1]) > budget:
                # (end - start) * counts[end - 1] grows with end: bisect for the largest fit.
                lo, hi = start + 1, end
                while lo < hi:
                    mid = (lo + hi + 1) // 2
                    if (mid - start) * int(counts[mid - 1]) <= budget:
                        lo = mid
                    else:
                        hi = mid - 1
                end = lo
            chunks.append((start, end))
            start = end
    return chunks


def dehomogenize(x: Tensor) -> Tensor:
    """(..., 3) homogeneous pixels -> (..., 2); NaN where the depth is <= MIN_DEPTH (behind)."""
    z = x[..., 2:]
    safe = torch.where(z > MIN_DEPTH, z, torch.ones_like(z))
    uv = x[..., :2] / safe
    return torch.where(z > MIN_DEPTH, uv, torch.full_like(uv, math.nan))
