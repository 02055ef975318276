"""The tables the searches read instead of the maps, and how a point finds its entry in them.

Level 0 is the conservative table: one read at ``[floor(v) + 1, floor(u) + 1]`` gives the
largest of the 2x2 pixel centers around ``(u, v)``, the value that
:func:`crossview.geometry.sampling.sample_maps` computes from four reads. The compiled search
reads level 0 only; the pruned tensor search also reads the pyramid above it (level l: the max
over windows of 2**l x 2**l entries), whose entries bound every sample of a segment between two
coarse samples (:func:`bound_index`).
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from crossview.geometry.sampling import MIN_DEPTH

# Levels of the bound pyramid: level l holds the max of the conservative table over windows of
# 2**l x 2**l entries. A coarse segment spans at most COARSE_SPACING * MAX_STEP_PX = 4 pixels
# (tensor_search, plans) in each source that sees it, a box of at most 6 entries a side; levels
# 0..4 serve up to 16.
BOUND_LEVELS = 5
# A segment's box must lie this far (pixels) inside a source's map, and its depth clear of the
# camera plane, for the map to bound it: it absorbs the rounding of the samples' projections.
BOUND_MARGIN_PX = 1e-2


def lookup_tables(maps: Tensor) -> Tensor:
    """Per-source value and bound tables, flattened into one row per batch item.

    maps: (B, n, H, W) -> (B, n * L * (H+1) * (W+1) + 2), L = BOUND_LEVELS, laid out as
    [source][level][row][column], then two entries: at T - 2 the no-evidence value 1 (what a
    point outside a map reads, :func:`value_index`), at T - 1 a bound of every read of the
    item, ``max(1, largest map value)`` (what a segment that the pyramid cannot bound is bounded
    by, :func:`bound_index`). Maps may hold values above 1 (``subject_probability``, the sum of
    a softmax's subject channels, rounds above 1): bounding such a segment by 1 skipped
    segments that held the maximum. For maps in [0, 1] both entries are 1.

    Level 0 is the conservative table: entry ``[floor(v) + 1, floor(u) + 1]`` is the largest of
    the 2x2 pixel centers around ``(u, v)`` with the index clamping of :func:`sample_maps`
    (edge-replicated), so one read replaces four. Level l holds the max of level 0 over the
    window of 2**l x 2**l entries whose top-left entry it indexes (entries beyond the table do
    not count).
    """
    B, n, H, W = maps.shape
    cells = (H + 1) * (W + 1)
    flat = maps.new_empty(B, n * BOUND_LEVELS * cells + 2)
    flat[:, -2] = 1.0
    flat[:, -1] = maps.reshape(B, -1).amax(1).clamp(min=1.0) if maps.numel() else 1.0
    levels = flat[:, :-2].view(B, n, BOUND_LEVELS, H + 1, W + 1)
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
    Where not ok, some sample may be outside the map (worth 1) or the box too large: the
    sentinel, which must index a bound of every read (:func:`lookup_tables`' last entry,
    ``max(1, largest map value)``; not the no-evidence 1, which bounds nothing on maps above 1).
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


def product_of_reads(table: Tensor, index: Tensor, robust: int = 0) -> Tensor:
    """table (B, T), index (n, ...) -> (B, ...): the entries read, combined over sources by
    :func:`combine_factors` (the product in source order for ``robust = 0``)."""
    values = table.index_select(1, index.reshape(-1)).reshape(table.shape[0], *index.shape)
    return combine_factors([values[:, i] for i in range(index.shape[0])], robust)


def combine_factors(factors: Sequence[Tensor], robust: int = 0) -> Tensor:
    """One point's belief from its per-source factors (n tensors of one shape, in source order).

    ``robust = 0``: their product in source order (Eq. maxpool). ``robust = k > 0``: the
    product of all factors but the k smallest, i.e. the k sources that carve the point most
    are ignored; on binary masks a point is carved only where more than k sources say
    background. Computed by inserting each factor into a sorted list of the k smallest so far
    (started at k ones, the no-evidence value: beliefs lie in [0, 1]), the factor pushed out of
    the list multiplying the product: ``value = c_0 c_1 ... c_{n-1}`` in source order, where
    ``c_i`` is the (k+1)-th smallest of the first i+1 factors and k ones. Each ``c_i`` is an
    order statistic, nondecreasing in every factor, and rounding is monotone, so the computed
    value is nondecreasing in every factor: the pruned search's bounds stay bounds. The same
    sequence of minima, maxima and products as the compiled kernel's, so values agree bitwise;
    with autograd, the gradient reaches the kept factors only (a tie splits it, as
    :func:`torch.maximum` does).
    """
    if robust == 0:
        value = factors[0]
        for factor in factors[1:]:
            value = value * factor
        return value
    smallest = [torch.ones_like(factors[0]) for _ in range(robust)]  # ascending
    value = None
    for factor in factors:
        carry = factor
        for j in range(robust):
            smallest[j], carry = torch.minimum(smallest[j], carry), torch.maximum(smallest[j], carry)
        value = carry if value is None else value * carry
    return value
