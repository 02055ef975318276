"""The search along rays: each ray's best sample, found without autograd, then evaluated with it.

:func:`search_rays` is the core of Eq. maxpool for a :class:`~.plans.RayPlan`. Which search finds
the winners is chosen here: the compiled search (:mod:`.compiled`) for CPU tensors, the pruned
tensor search (:mod:`.tensor_search`) elsewhere; both return the reference's winners, so the
choice changes speed only. :func:`search_mode` forces one for a block of code (tests compare
them, benchmarks time them).
"""
from __future__ import annotations

import contextlib
import contextvars
from typing import Iterator

import torch
from torch import Tensor

from crossview.geometry.sampling import dehomogenize, sample_maps
from crossview.geometry.transfer.compiled import EXACT_INDEX_LIMIT, best_samples_compiled
from crossview.geometry.transfer.plans import RayPlan
from crossview.geometry.transfer.tables import combine_factors
from crossview.geometry.transfer.tensor_search import best_samples_exhaustive, best_samples_pruned

# "auto": the compiled search for CPU tensors, the tensor search (best_samples_pruned)
# elsewhere; "tensor": the tensor search everywhere.
SEARCHES = ("auto", "tensor")
# A context variable, not a module global: search_mode's choice holds in its own block (and
# thread) only, and ends with it even when the block raises.
_SEARCH: contextvars.ContextVar[str] = contextvars.ContextVar("crossview_transfer_search", default="auto")


@contextlib.contextmanager
def search_mode(search: str) -> Iterator[None]:
    """Run the transfers of the ``with`` block with ``search`` (one of ``SEARCHES``).

    The results are the same either way (the searches find the same winners); only the speed
    differs. In the current thread (and context) only: a thread started inside the block uses
    ``"auto"``.
    """
    if search not in SEARCHES:
        raise ValueError(f"search: expected one of {SEARCHES}, got {search!r}")
    token = _SEARCH.set(search)
    try:
        yield
    finally:
        _SEARCH.reset(token)


def search_rays(probs: Tensor, plan: RayPlan, max_memory_bytes: int, *, exhaustive: bool = False,
                robust: int = 0) -> Tensor:
    """Max over samples of the product of source beliefs, per ray (the core of Eq. maxpool).

    probs: (B, n, H, W); plan: where to sample (:class:`RayPlan`). Returns (B, P),
    differentiable w.r.t. probs; rays outside the plan (missing the ROI) get 0. robust: each
    sample's product leaves out its ``robust`` smallest factors
    (:func:`~crossview.geometry.transfer.tables.combine_factors`); 0 is Eq. maxpool as is.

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
            _, corners, inside = best_samples_compiled(probs.detach(), plan, robust)
        out = probs.new_zeros(probs.shape[0], plan.pixels)
        return out.index_copy(1, plan.rays, value_at_corners(probs, corners, inside, robust))
    with torch.no_grad():
        if exhaustive:
            best_k = best_samples_exhaustive(probs.detach(), plan, max_memory_bytes, robust=robust)  # (B, R)
        else:
            best_k = best_samples_pruned(probs.detach(), plan, max_memory_bytes, ties=ties, robust=robust)
    best_t = plan.first + plan.step * best_k.to(plan.first.dtype)
    if exhaustive:  # the reference: sample_maps, one source at a time
        factors = [sample_maps(probs[:, i], dehomogenize(plan.a[i][None] + best_t[..., None] * plan.b[i][None]))
                   for i in range(probs.shape[1])]  # (B, R) each
        value = combine_factors(factors, robust)
    else:
        value = winners_value(probs, plan, best_t, robust)
    out = value.new_zeros(probs.shape[0], plan.pixels)
    return out.index_copy(1, plan.rays, value)


def use_compiled_search(probs: Tensor) -> bool:
    """The compiled search for CPU maps whose table its float indices address exactly, unless
    :func:`search_mode` asks for the tensor search."""
    if _SEARCH.get() != "auto" or probs.device.type != "cpu":
        return False
    _, maps, H, W = probs.shape
    return maps * (H + 1) * (W + 1) + 1 < EXACT_INDEX_LIMIT[probs.dtype]


def value_at_corners(probs: Tensor, corners: Tensor, inside: Tensor, robust: int = 0) -> Tensor:
    """The winners' values with autograd, from their corners (4, n, B, R) and inside (n, B, R).

    The arithmetic of :func:`winners_value` (maximum of the corners in the same order, factor 1
    outside a map, :func:`combine_factors` in source order), so values and gradients are the same.
    """
    # index_select, not indexing: many rays share a winning pixel, and indexing's backward
    # (index_put_ accumulating) sums in thread order on a multi-threaded CPU, so the same spec
    # trained to different models; index_select's backward sums in index order.
    c = probs.reshape(-1).index_select(0, corners.reshape(-1)).reshape(corners.shape)
    values = torch.maximum(torch.maximum(torch.maximum(c[0], c[1]), c[2]), c[3])
    factors = torch.where(inside, values, torch.ones_like(values))
    return combine_factors(factors.unbind(0), robust)


def winners_value(probs: Tensor, plan: RayPlan, best_t: Tensor, robust: int = 0) -> Tensor:
    """Product over sources of :func:`sample_maps` at the winners, all sources in one read.

    probs (B, n, H, W), best_t (B, R) -> (B, R), with autograd; robust: as :func:`search_rays`. Same arithmetic as the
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
    return combine_factors(factors.unbind(0), robust)
