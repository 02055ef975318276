"""The search along rays in tensor code: the reference (exhaustive) and the exact pruned search.

Both return each ray's winning sample index, the first sample of largest product of source
beliefs; the pruned search returns the same index as the reference on every ray
(:func:`best_samples_pruned` proves it) and is what runs on CUDA. On the CPU
:mod:`.compiled` runs instead (:func:`crossview.geometry.transfer.search.search_rays` chooses).
Neither takes gradients: the search turns each ray into one winning sample, and only that
sample is evaluated again with autograd.
"""
from __future__ import annotations

import torch
from torch import Tensor

from crossview.geometry.sampling import dehomogenize, sample_maps
from crossview.geometry.transfer.plans import RayPlan, sorted_by_count
from crossview.geometry.transfer.tables import (BOUND_LEVELS, bound_index, clear_of_border, combine_factors,
                                                lookup_tables, pixel_positions, product_of_reads, value_index)

# ------------------------------------------------------------------------------ the reference
def best_samples_exhaustive(maps: Tensor, plan: RayPlan, max_memory_bytes: int, *, robust: int = 0) -> Tensor:
    """Reference search: every sample of every ray, 4-corner :func:`sample_maps`. (B, R) int64.

    Returns each ray's winning sample index k (the first one, where several tie). robust: a
    sample's value leaves out its ``robust`` smallest factors (:func:`.tables.combine_factors`).
    """
    B, n = maps.shape[:2]
    first, step, counts = plan.first, plan.step, plan.counts
    itemsize = maps.element_size()
    bytes_per_sample = 2 * (itemsize * (1 + n * (5 + 2 * B) + B * (1 + 2 * robust)) + 8 * 4)
    best_k = torch.zeros(B, counts.shape[0], dtype=torch.long, device=maps.device)
    for idx, samples in plan_chunks(counts, bytes_per_sample, max_memory_bytes):
        k = torch.arange(samples, device=maps.device, dtype=first.dtype)
        # Padding repeats a ray's last sample, which never wins over its first occurrence.
        k = torch.minimum(k, (counts[idx] - 1).to(first.dtype)[:, None])
        t = first[idx, None] + step[idx, None] * k  # (R, S)
        factors = []
        for i in range(n):
            uv = dehomogenize(plan.a[i][idx, None, :] + t[..., None] * plan.b[i][idx, None, :])
            factors.append(sample_maps(maps[:, i], uv.reshape(-1, 2)).reshape(B, *t.shape))
        best_k[:, idx] = combine_factors(factors, robust).argmax(dim=-1)  # first maximum
    return best_k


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


# ------------------------------------------------------------------------------ the pruned search
# Spacing, in samples, of the coarse pass of the pruned search (measured in docs/benchmarks.md).
COARSE_SPACING = 8


def best_samples_pruned(maps: Tensor, plan: RayPlan, max_memory_bytes: int, *, ties: bool = True,
                        stats: dict | None = None, robust: int = 0) -> Tensor:
    """Each ray's winning sample index (B, R), equal to :func:`best_samples_exhaustive`'s.

    Two passes over each chunk of rays (rays sorted by sample count, padded to the longest):

    1. Coarse: the samples k = 0, G, 2G, ... and the last one (G = COARSE_SPACING), evaluated
       exactly. Their best value LB is a lower bound of the ray's max, reached first at the
       coarse sample k_win. Between consecutive coarse samples lies a segment of at most G - 1
       interior samples; the pyramid of :func:`lookup_tables` gives, per source, an upper bound
       of their values (:func:`bound_index`), and the product of the bounds, UB, bounds every
       interior sample's product (a product of nonnegative factors is monotone in each, in
       floating point too; so is the robust product, ``robust > 0``, see
       :func:`.tables.combine_factors`). A segment the pyramid cannot bound (an end near or
       outside a map, or too long a box) is bounded by ``max(1, largest map value)``, which
       bounds the no-evidence 1 and every read, also on maps above 1. Maps must be nonnegative
       (the entry points refuse others: with a negative factor a product of bounds bounds
       nothing).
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

    robust: values leave out their ``robust`` smallest factors (:func:`.tables.combine_factors`),
    bounds too.

    stats: if a dict, receives the numbers of sample values the reference reads (``samples``:
    rays' samples x batch) and this search reads in each pass (``coarse_samples``,
    ``fine_samples``, padding included).
    """
    ordered, order = sorted_by_count(plan)
    if order is not None:
        best_sorted = best_samples_pruned(maps, ordered, max_memory_bytes, ties=ties, stats=stats, robust=robust)
        return torch.empty_like(best_sorted).index_copy_(1, order, best_sorted)
    B, _, H, W = maps.shape
    n = plan.a.shape[0]  # maps holds n maps per job: (B, jobs * n, H, W)
    device, G = maps.device, COARSE_SPACING
    table = lookup_tables(maps)
    job_block = n * BOUND_LEVELS * (H + 1) * (W + 1)
    # Points outside a map read the no-evidence 1 (T - 2); segments the pyramid cannot bound
    # read the bound of every read, max(1, largest map value) (T - 1): lookup_tables.
    sentinel, unbounded = table.shape[1] - 2, table.shape[1] - 1
    counts = plan.counts
    best_k = torch.zeros(B, counts.shape[0], dtype=torch.long, device=device)
    itemsize = maps.element_size()
    # Per sample at worst (every segment refined): t, k, per source 3 homogeneous coordinates
    # + 2 uv + index, B values and the product; x2 for temporaries.
    bytes_per_sample = 2 * (itemsize * (2 + n * (5 + B) + B * (1 + 2 * robust)) + 4 * n + 8 * 2)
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
        lower, k_win = first_max(product_of_reads(table, value_index(uv, inside, H, W, sentinel, offset), robust), k)
        if stats is not None:
            stats["coarse_samples"] += B * k.numel()
        if M == 1:
            best_k[:, start:end] = k_win
            continue
        # ---- bounds of the segments between consecutive coarse samples -----------------------
        clear = clear_of_border(x, uv, H, W)
        ok = clear[..., :-1] & clear[..., 1:]
        bound = bound_index(uv[:, :, :-1], uv[:, :, 1:], ok, H, W, unbounded, offset)
        product = product_of_reads(table, bound, robust)  # (B, R, M-1)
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
        fine, k_fine = first_max(product_of_reads(table.reshape(1, -1), index, robust), kk)  # (1, C)
        best = lower.reshape(-1).scatter_reduce(0, row, fine[0], "amax").reshape(B, R)
        big = torch.iinfo(torch.long).max
        k_best = torch.where(lower == best, k_win, torch.full_like(k_win, big)).reshape(-1)
        k_best = k_best.scatter_reduce(0, row, torch.where(fine[0] == best.reshape(-1)[row], k_fine[0],
                                                           torch.full_like(k_fine[0], big)), "amin")
        best_k[:, start:end] = k_best.reshape(B, R)
    return best_k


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
