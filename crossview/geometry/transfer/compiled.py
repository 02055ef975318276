"""The search along rays, compiled (numba): the CPU fast path of :func:`.search.search_rays`.

The search finds, for every ray of a :class:`.plans.RayPlan`, the first sample of largest
product of conservatively read source beliefs: exactly what
:func:`.tensor_search.best_samples_exhaustive` returns, with the same arithmetic (``t = first + step
k``, ``x = a + t b``, ``u = x / z``, one read of the level-0 conservative table, the product in
source order), so the winners are bitwise the reference's. Eager PyTorch pays ~5-10 us per
operation and materialises every sample; a compiled, vectorised loop per ray pays neither
(docs/benchmarks.md has the measured speed-up).

On CUDA tensors :func:`.tensor_search.best_samples_pruned` (tensor code) is used instead.
"""
from __future__ import annotations

import os
import threading

import numba
import numpy as np
import torch
from torch import Tensor

from crossview.geometry.sampling import MIN_DEPTH
from crossview.geometry.transfer.tables import conservative_level0

# Rays per work item of the search (the parallel kernel's unit of scheduling).
CHUNK = 64
# The kernel computes table indices in the table's float type; integers are exact below these.
EXACT_INDEX_LIMIT = {torch.float32: 2**24, torch.float64: 2**53}

# numba's OpenMP layer shares the OpenMP runtime torch loaded: launching its pool set torch's
# thread count from 1 to 2 behind the caller's back (measured), and its idle threads spin
# after each kernel. The workqueue layer is numba's own; it is not re-entrant, hence the lock.
if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"
_KERNEL_LOCK = threading.Lock()


@numba.njit(inline="always", error_model="numpy")
def _layout(table, counts, consts, H, W):
    """A kernel's scalars: B, R, maps per batch item, chunks of CHUNK rays, and consts by name
    (min_depth, lo, u_hi, v_hi, row_step, no_evidence)."""
    maps_per_item = (table.shape[1] - 1) // ((H + 1) * (W + 1))  # the last entry is the sentinel
    chunks = (counts.shape[0] + CHUNK - 1) // CHUNK
    return (table.shape[0], counts.shape[0], maps_per_item, chunks,
            consts[0], consts[1], consts[2], consts[3], consts[4], consts[5])


@numba.njit(inline="always", error_model="numpy")
def _first_max(values, c):
    """The index of the first largest of ``values[:c]`` (0 when c is 0)."""
    # The largest product, over 8 interleaved running maxima: one running maximum is a
    # chain of dependent compares that the compiler does not vectorise (a float max
    # reduction needs fast-math), and it cost ~25% of the kernel (docs/benchmarks.md).
    # The maximum of non-negative, non-NaN values does not depend on the order.
    m0 = values[0]
    m1, m2, m3, m4, m5, m6, m7 = m0, m0, m0, m0, m0, m0, m0
    k = 0
    while k + 8 <= c:
        m0, m1 = max(m0, values[k]), max(m1, values[k + 1])
        m2, m3 = max(m2, values[k + 2]), max(m3, values[k + 3])
        m4, m5 = max(m4, values[k + 4]), max(m5, values[k + 5])
        m6, m7 = max(m6, values[k + 6]), max(m7, values[k + 7])
        k += 8
    while k < c:
        m0 = max(m0, values[k])
        k += 1
    best = max(max(max(m0, m1), max(m2, m3)), max(max(m4, m5), max(m6, m7)))
    at = 0
    for k in range(c):
        if values[k] == best:
            at = k
            break
    return at


@numba.njit(inline="always", error_model="numpy")
def _winner_corners(a, b, t_win, start, end, n, bi, job, maps_per_item, H, W, consts, corners, inside_at):
    """Writes corners and inside_at of the winners ``t_win`` of rays start..end-1 of item bi."""
    min_depth, lo, u_hi, v_hi = consts[0], consts[1], consts[2], consts[3]
    # The winners' corners, with search.winners_value's arithmetic and clamping; a
    # loop over the chunk's rays per source, which the compiler vectorises (stores in
    # ray order: corners is (4, n, B, R)).
    for i in range(n):
        for r in range(start, end):
            t = t_win[r - start]
            x = a[i, r, 0] + t * b[i, r, 0]
            y = a[i, r, 1] + t * b[i, r, 1]
            z = a[i, r, 2] + t * b[i, r, 2]
            u = x / z
            v = y / z
            inside = (z > min_depth) & (u >= lo) & (u <= u_hi) & (v >= lo) & (v <= v_hi)
            u0 = np.int64(np.floor(u)) if inside else 0
            v0 = np.int64(np.floor(v)) if inside else 0
            base = (bi * maps_per_item + job[r] * n + i) * (H * W)
            u_a, u_b = min(max(u0, 0), W - 1), min(max(u0 + 1, 0), W - 1)
            v_a, v_b = min(max(v0, 0), H - 1) * W, min(max(v0 + 1, 0), H - 1) * W
            corners[0, i, bi, r] = base + v_a + u_a
            corners[1, i, bi, r] = base + v_b + u_a
            corners[2, i, bi, r] = base + v_a + u_b
            corners[3, i, bi, r] = base + v_b + u_b
            inside_at[i, bi, r] = inside


@numba.njit(inline="always", error_model="numpy")
def _read(row, ax, ay, az, bx, by, bz, base, t, min_depth, lo, u_hi, v_hi, row_step, no_evidence):
    """The conservative table entry of a source at the ray point of parameter t (1 outside the
    map or behind the source): the read of both kernels."""
    # Table indices in the table's float type: exact below 2**24 entries (float32; the caller
    # checks), and 8 float lanes per vector instead of 4 int64 ones (~8% faster than int64
    # index arithmetic in an ad-hoc comparison of kernel variants; docs/benchmarks.md).
    x = ax + t * bx
    y = ay + t * by
    z = az + t * bz
    u = x / z
    v = y / z
    inside = (z > min_depth) & (u >= lo) & (u <= u_hi) & (v >= lo) & (v <= v_hi)
    index = base + np.floor(v) * row_step + np.floor(u)
    # An unsigned index skips numba's negative-index wraparound (measured ~3% faster).
    return row[np.uint64(index if inside else no_evidence)]


# Unit of the error bound of one projection in the plan's dtype (:func:`_sample_range`): 8 times
# float32's (float64's) unit roundoff, a generous margin over the few roundings it bounds.
RANGE_EPS = {torch.float32: 2.0**-21, torch.float64: 2.0**-50}


@numba.njit(inline="always", error_model="numpy")
def _clip(t_lo, t_hi, alpha, beta):
    """[t_lo, t_hi] cut to where alpha + beta t >= 0 (empty: t_lo > t_hi)."""
    if beta > 0.0:
        t_lo = max(t_lo, -alpha / beta)
    elif beta < 0.0:
        t_hi = min(t_hi, -alpha / beta)
    elif alpha < 0.0:
        t_hi = -np.inf
    return t_lo, t_hi


@numba.njit(inline="always", error_model="numpy")
def _sample_range(ax, ay, az, bx, by, bz, first, step, c, W, H, eps):
    """Samples ``klo..khi`` of a ray outside of which the read of a source is surely 1.

    Sample k is read at t = first + step k, its point ``a + t b`` (homogeneous pixels): it is
    inside the source's map when the depth z > MIN_DEPTH and u = x / z, v = y / z lie in
    [-0.5, W - 0.5] x [-0.5, H - 0.5], each tested in the plan's dtype. Here, in float64 and
    exactly up to float64 rounding, the t where the point lies within the map grown by 1 pixel
    are an interval (z > 0 on the whole ray, so each bound is linear in t); its samples, 2 more
    on each side, are the range. Outside it the exact point is more than a pixel off the map, and
    the plan dtype's error on u or v, bounded from the ray's magnitudes (``eps`` A below), is
    under a quarter pixel, so its test says outside: the read is the no-evidence 1, bitwise.
    Where that bound does not hold (a ray near the source's focal plane, huge coordinates, a
    step below the rounding of t) the range is every sample: exact, only slower.
    Returns (klo, khi) with 0 <= klo, khi <= c - 1, or klo > khi when no sample can be inside.
    """
    if c <= 1 or not step > 0.0:
        return 0, c - 1
    t_end = first + step * (c - 1)
    T = max(abs(first), abs(t_end))
    A = max(max(abs(ax), abs(ay)), abs(az)) + T * max(max(abs(bx), abs(by)), abs(bz))
    ea = eps * A
    z_min = min(az + first * bz, az + t_end * bz)
    # The rounding of t itself: the range's margin of 2 samples must exceed it.
    if not (step > 8.0 * eps * (abs(first) + step * c)) or not (z_min > 4.0 * ea):
        return 0, c - 1
    U = max(W, H) + 2.0
    if not (ea * (1.0 + U) / (z_min - ea) + eps * U <= 0.25):
        return 0, c - 1
    t_lo, t_hi = -np.inf, np.inf
    lo, u_hi, v_hi = -1.5, W + 0.5, H + 0.5  # the map's bounds grown by one pixel
    t_lo, t_hi = _clip(t_lo, t_hi, ax - lo * az, bx - lo * bz)
    t_lo, t_hi = _clip(t_lo, t_hi, u_hi * az - ax, u_hi * bz - bx)
    t_lo, t_hi = _clip(t_lo, t_hi, ay - lo * az, by - lo * bz)
    t_lo, t_hi = _clip(t_lo, t_hi, v_hi * az - ay, v_hi * bz - by)
    if not (t_lo <= t_hi):
        return c, c - 1
    k_lo = (t_lo - first) / step - 2.0
    k_hi = (t_hi - first) / step + 2.0
    klo = 0 if not (k_lo > 0.0) else (c if k_lo >= c else np.int64(np.floor(k_lo)))
    khi = c - 1 if not (k_hi < c - 1) else (-1 if k_hi < 0.0 else np.int64(np.ceil(k_hi)))
    return klo, khi


@numba.njit(error_model="numpy", nogil=True, cache=True)
def _ray_ranges(a, b, r, first_r, step_r, c, n, W, H, eps, capped, ranges):
    """Ray r's :func:`_sample_range` per source, into ranges (n, 2); returns how many samples
    the search needs: c, or with ``capped`` (no product exceeds 1) up to the first sample that
    no range holds.

    A function call of its own, not inlined: inlined, the kernel measured 2-3x slower (the
    compiler stopped vectorising its loops over samples)."""
    for i in range(n):
        klo, khi = _sample_range(np.float64(a[i, r, 0]), np.float64(a[i, r, 1]), np.float64(a[i, r, 2]),
                                 np.float64(b[i, r, 0]), np.float64(b[i, r, 1]), np.float64(b[i, r, 2]),
                                 np.float64(first_r), np.float64(step_r), c, W, H, eps)
        ranges[i, 0], ranges[i, 1] = klo, khi
    if not capped:
        return c
    # The first sample outside every range (c: none), found by jumping over ranges.
    k0, moved = 0, True
    while moved and k0 < c:
        moved = False
        for i in range(n):
            if ranges[i, 0] <= k0 and k0 <= ranges[i, 1]:
                k0, moved = ranges[i, 1] + 1, True
    return min(c, k0 + 1)


@numba.njit(parallel=True, cache=True, nogil=True, error_model="numpy")
def sample_ranges(a, b, first, step, counts, W, H, eps):
    """(n, R, 2) int64: :func:`_sample_range` of every ray and source (tests check it)."""
    n, R = a.shape[0], counts.shape[0]
    out = np.empty((n, R, 2), dtype=np.int64)
    for r in numba.prange(R):
        for i in range(n):
            klo, khi = _sample_range(np.float64(a[i, r, 0]), np.float64(a[i, r, 1]), np.float64(a[i, r, 2]),
                                     np.float64(b[i, r, 0]), np.float64(b[i, r, 1]), np.float64(b[i, r, 2]),
                                     np.float64(first[r]), np.float64(step[r]), counts[r], W, H, eps)
            out[i, r, 0] = klo
            out[i, r, 1] = khi
    return out


@numba.njit(parallel=True, cache=True, nogil=True, error_model="numpy")
def _first_max_kernel(table, n, H, W, a, b, first, step, counts, job, consts, bases, ks, capped, eps, best_k,
                      corners, inside_at):
    """The search of every ray of every batch item; rays in parallel chunks of CHUNK.

    table (B, T) from :func:`conservative_table`; a, b (n, R, 3); first, step (R,); counts (R,)
    int64; job (R,) int64; consts = [MIN_DEPTH, -0.5, W - 0.5, H - 0.5, W + 1, T - 1], bases
    (jobs * n,) = the table entry [1, 1] of each map, and ks (K,) = 0, 1, ... in the plan's dtype
    (so every operation stays in that dtype, as in the tensor reference).
    Writes best_k (B, R) int64; and for the winner of every ray, per source i, the flat
    indices into the maps (B, jobs * n, H, W) of its 2x2 pixel corners, corners (4, n, B, R),
    in the order of search.winners_value, and whether it is inside the map, inside_at (n, B, R).

    Per ray, every sample's product is computed source by source into a buffer, in loops
    without branches (selects only), which the compiler vectorises; then the first maximum.
    Exhaustive: measured faster than pruning with branches (docs/benchmarks.md). A point
    behind the source divides by z <= 0 (inf or NaN, error_model="numpy"): it is masked out.

    Compiled with parallel=True even for one thread: the same loop in a plain njit function
    measured 2.5x slower (numba's parallel lowering marks the body's arrays as not aliasing,
    which we take to be what lets the compiler vectorise it).

    Two exact skips (issue 24). A source is read only on the samples of its
    :func:`_sample_range`: outside it every read is the no-evidence 1 and ``values * 1`` is
    ``values``, bitwise. With ``capped`` (every table entry in [0, 1], so no product exceeds 1),
    a sample outside every source's range has the value 1, the largest there is, so the first
    maximum is at or before the first such sample and the ray is searched up to it only. In the
    cut crops of zoomed rigs the ROI overflows the sources' maps and most rays have such
    samples (docs/benchmarks.md).
    """
    B, R, maps_per_item, chunks, min_depth, lo, u_hi, v_hi, row_step, no_evidence = _layout(table, counts, consts, H, W)
    for bi in range(B):
        row = table[bi]
        for chunk in numba.prange(chunks):
            values = np.empty(ks.shape[0], dtype=table.dtype)
            t_win = np.empty(CHUNK, dtype=table.dtype)
            ranges = np.empty((n, 2), dtype=np.int64)
            start, end = chunk * CHUNK, min(R, chunk * CHUNK + CHUNK)
            for r in range(start, end):
                c, first_r, step_r = counts[r], first[r], step[r]
                c_used = _ray_ranges(a, b, r, first_r, step_r, c, n, W, H, eps, capped, ranges)
                for k in range(c_used):
                    values[k] = 1.0
                for i in range(n):
                    ax, ay, az = a[i, r, 0], a[i, r, 1], a[i, r, 2]
                    bx, by, bz = b[i, r, 0], b[i, r, 1], b[i, r, 2]
                    # Entry [floor(v) + 1, floor(u) + 1] of source i's table (of ray r's job).
                    base = bases[job[r] * n + i]
                    # Only the samples of the source's range: outside it every read is 1. Unsigned
                    # bounds: with signed ones numba's negative-index wraparound stopped the compiler
                    # from vectorising the loop (measured 2-3x slower).
                    k_start = np.uint64(ranges[i, 0])
                    k_stop = np.uint64(max(ranges[i, 0], min(ranges[i, 1] + 1, c_used)))
                    for k in range(k_start, k_stop):
                        # 1 * f == f: the product in source order, as the reference's.
                        values[k] = values[k] * _read(row, ax, ay, az, bx, by, bz, base, first_r + step_r * ks[k],
                                                      min_depth, lo, u_hi, v_hi, row_step, no_evidence)
                at = _first_max(values, c_used)
                best_k[bi, r] = at
                t_win[r - start] = first_r + step_r * ks[at]
            _winner_corners(a, b, t_win, start, end, n, bi, job, maps_per_item, H, W, consts, corners, inside_at)


@numba.njit(parallel=True, cache=True, nogil=True, error_model="numpy")
def _first_max_robust_kernel(table, n, H, W, a, b, first, step, counts, job, consts, bases, ks, robust, best_k,
                             corners, inside_at):
    """:func:`_first_max_kernel` where a sample's value leaves out its ``robust`` (>= 1) smallest factors.

    The same arguments (and ``robust``), reads, first maximum and corners. Per source, each
    factor goes through the ascending list of the sample's smallest factors so far (started at
    ones) and what falls out multiplies the sample's value: the minima, maxima and products of
    :func:`.tables.combine_factors`, in its order, so the winners are bitwise the reference's.
    Each place of the list is updated in a loop over the samples of its own, without branches.
    A separate kernel, not a branch in :func:`_first_max_kernel`: with the robust loops beside it
    the plain product's loop measured 3-4x slower (the compiler stopped vectorising it).
    """
    B, R, maps_per_item, chunks, min_depth, lo, u_hi, v_hi, row_step, no_evidence = _layout(table, counts, consts, H, W)
    for bi in range(B):
        row = table[bi]
        for chunk in numba.prange(chunks):
            t_win = np.empty(CHUNK, dtype=table.dtype)
            values = np.empty(ks.shape[0], dtype=table.dtype)
            low0 = np.empty(ks.shape[0], dtype=table.dtype)  # the list's first place, per sample
            smallest = np.empty((robust - 1, ks.shape[0]), dtype=table.dtype)  # its other places
            carry = np.empty(ks.shape[0], dtype=table.dtype)  # what falls out of it
            start, end = chunk * CHUNK, min(R, chunk * CHUNK + CHUNK)
            for r in range(start, end):
                c, first_r, step_r = counts[r], first[r], step[r]
                for k in range(c):
                    values[k] = 1.0
                    low0[k] = 1.0
                for j in range(robust - 1):
                    for k in range(c):
                        smallest[j, k] = 1.0
                for i in range(n):
                    ax, ay, az = a[i, r, 0], a[i, r, 1], a[i, r, 2]
                    bx, by, bz = b[i, r, 0], b[i, r, 1], b[i, r, 2]
                    base = bases[job[r] * n + i]
                    # The read and the list's first place, each further place, the product: loops of
                    # their own over the samples, each touching few arrays, and the places read as
                    # [j, k], not through row views. Measured on a 15-source hull (process time, one
                    # thread): 15.6 ms at robust 1 against 14.5 ms for the plain kernel; two places
                    # updated in one loop, or row views, 53-59 ms (the compiler stops vectorising).
                    for k in range(c):
                        f = _read(row, ax, ay, az, bx, by, bz, base, first_r + step_r * ks[k], min_depth, lo,
                                  u_hi, v_hi, row_step, no_evidence)
                        m = low0[k]
                        low0[k] = min(m, f)
                        carry[k] = max(m, f)
                    for j in range(robust - 1):
                        for k in range(c):
                            m, f = smallest[j, k], carry[k]
                            smallest[j, k] = min(m, f)
                            carry[k] = max(m, f)
                    for k in range(c):
                        values[k] = values[k] * carry[k]
                at = _first_max(values, c)
                best_k[bi, r] = at
                t_win[r - start] = first_r + step_r * ks[at]
            _winner_corners(a, b, t_win, start, end, n, bi, job, maps_per_item, H, W, consts, corners, inside_at)


def conservative_table(maps: Tensor) -> Tensor:
    """maps (B, m, H, W) -> (B, m * (H+1) * (W+1) + 1): level 0 of :func:`.tables.lookup_tables`.

    Entry ``[floor(v) + 1, floor(u) + 1]`` of map j's block is the largest of the 2x2 pixel
    centers around (u, v), edge-replicated; the last entry is the no-evidence value 1.
    """
    B = maps.shape[0]
    return torch.cat([conservative_level0(maps).reshape(B, -1), maps.new_ones(B, 1)], 1)


def best_samples_compiled(maps: Tensor, plan, robust: int = 0) -> tuple[Tensor, Tensor, Tensor]:
    """Each ray's winning sample, equal to :func:`.tensor_search.best_samples_exhaustive`'s, and its corners.

    maps: (B, jobs * n, H, W) on the CPU, float32 or float64, the plan's dtype; plan: a
    :class:`.plans.RayPlan` (``plan.job`` says which job's maps a ray reads; rays in any
    order); robust: a sample's value leaves out its ``robust`` smallest factors
    (:func:`.tables.combine_factors`, 0: the plain product). Returns best_k (B, R) int64; corners (4, n, B, R) int64, flat indices into maps of
    the winner's 2x2 pixel corners per source; inside (n, B, R) bool: the winner projects into
    source i's map (else source i gives no evidence there: factor 1).
    """
    B, _, H, W = maps.shape
    n, R = plan.a.shape[0], plan.counts.shape[0]
    dtype = plan.first.dtype
    best_k = np.zeros((B, R), dtype=np.int64)
    corners = np.zeros((4, n, B, R), dtype=np.int64)
    inside = np.zeros((n, B, R), dtype=np.bool_)
    if R > 0:
        table = conservative_table(maps.detach().to(dtype)).contiguous()
        np_dtype = np.float32 if dtype == torch.float32 else np.float64
        entries = table.shape[1]
        if entries >= EXACT_INDEX_LIMIT[dtype]:
            raise ValueError(f"maps: {entries} table entries per item are too many for exact {dtype} indices "
                             f"(limit {EXACT_INDEX_LIMIT[dtype]}); use the tensor search")
        consts = np.array([MIN_DEPTH, -0.5, W - 0.5, H - 0.5, W + 1, entries - 1], dtype=np_dtype)
        bases = (np.arange(table.shape[1] // ((H + 1) * (W + 1))) * ((H + 1) * (W + 1)) + W + 2).astype(np_dtype)
        ks = np.arange(int(plan.counts.max()) + 1, dtype=np_dtype)
        job = np.zeros(R, np.int64) if plan.job is None else plan.job.numpy().astype(np.int64)
        args = (table.numpy(), n, H, W, plan.a.contiguous().numpy(), plan.b.contiguous().numpy(),
                plan.first.contiguous().numpy(), plan.step.contiguous().numpy(),
                plan.counts.numpy().astype(np.int64), job, consts, bases, ks, best_k, corners, inside)
        with _KERNEL_LOCK:
            numba.set_num_threads(max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS)))
            if robust:
                _first_max_robust_kernel(*args[:13], int(robust), *args[13:])
            else:
                # Every entry in [0, 1] (NaN fails both tests): no product exceeds 1.
                low, high = torch.aminmax(table)
                capped = bool(low >= 0) and bool(high <= 1)
                _first_max_kernel(*args[:13], capped, RANGE_EPS[dtype], *args[13:])
    return torch.from_numpy(best_k), torch.from_numpy(corners), torch.from_numpy(inside)
