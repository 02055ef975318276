"""The per-view robust rule's half inside the transfer: sources left out by name, not by point.

``shape_transfer(robust=k)`` drops, at every point, the k factors that carve it most; on exact
data that gives back the band of the hull that one source alone carves, everywhere
(docs/transfer.md). The per-view rule instead leaves out the views that the calibration check
flags (``crossview.check.flag_views``) and keeps the exact product of all the others. Leaving a
source out is setting its map to 1, the value "no evidence" already has (outside a source's
image): the plan, the search and the gradient stay those of the exact transfer, and a source
left out can only enlarge the result, so it stays an upper bound.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor


def leave_out_sources(source_maps: Tensor, left_out: Sequence[bool] | Tensor) -> Tensor:
    """``source_maps`` (..., n, H, W) with the maps of the sources ``left_out`` (n bools) set to 1.

    Passed to :func:`shape_transfer` (or ``binary_hull``), those sources carve nothing; the
    result is differentiable in the other sources' maps (a left-out source gets no gradient).
    Bool maps stay bool (True: not carved). With nothing left out the input itself is returned.
    """
    left = torch.as_tensor(left_out, dtype=torch.bool, device=source_maps.device)
    n = source_maps.shape[-3] if source_maps.ndim >= 3 else None
    if left.ndim != 1 or left.shape[0] != n:
        raise ValueError(f"left_out: expected {n} bools, one per source of maps {tuple(source_maps.shape)}, "
                         f"got shape {tuple(left.shape)}")
    if not bool(left.any()):
        return source_maps
    return torch.where(left[:, None, None], torch.ones((), dtype=source_maps.dtype, device=source_maps.device),
                       source_maps)
