"""Binary visual hull seen from a target view (paper Eq. sfs).

``S_t(x) = 1`` when every source whose image holds the ray's point says foreground for some
point of the target ray inside the ROI, else 0: the shape transfer of thresholded masks.
With ``robust = k``, all but at most k of those sources must say foreground at that point.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from crossview.geometry.camera import Camera
from crossview.geometry.sampling import DEFAULT_MAX_MEMORY_BYTES
from crossview.geometry.transfer import shape_transfer


def may_be_subject(masks: Tensor, ignore: Tensor | None) -> Tensor:
    """Source masks with their ignored pixels (bool, broadcast to ``masks``) set to foreground.

    An ignored pixel's label is unknown (a void border, a "void" category): as a source of a
    hull or a transfer it may be subject, so it carves nothing and the hull stays an upper bound
    of the truth. ``ignore=None`` returns ``masks`` itself (today's path, bit for bit).
    """
    if ignore is None:
        return masks
    ignore = ignore.to(masks.device)
    if ignore.dtype != torch.bool:
        raise ValueError(f"ignore: expected a bool tensor, got {ignore.dtype}")
    if masks.dtype == torch.bool:
        return masks | ignore
    return torch.where(ignore, torch.ones((), dtype=masks.dtype, device=masks.device), masks)


def binary_hull(target: Camera, sources: Sequence[Camera], source_masks: Tensor, roi, threshold: float = 0.5,
                method: str = "rectified", *, tolerance_px: float = 0.0,
                max_memory_bytes: int = DEFAULT_MAX_MEMORY_BYTES, robust: int = 0,
                ignore: Tensor | None = None) -> Tensor:
    """The visual hull's silhouette in the target (Eq. sfs). No gradient.

    source_masks: (..., n, H, W) bool masks or maps, thresholded at ``threshold`` (``>=``).
    Returns a (..., H_t, W_t) bool map. Same rules as :func:`shape_transfer`: outside a
    source's image is not carved, rays that miss the ROI are False. ``robust = k``: a point is
    carved only where more than k sources say background (the same rule as the transfer's).
    ``ignore``: optional bool, broadcast to ``source_masks``: the sources' ignored pixels, which
    carve nothing (:func:`may_be_subject`).
    """
    if not isinstance(source_masks, Tensor):
        raise ValueError(f"source_masks: expected a torch.Tensor, got {type(source_masks).__name__}")
    with torch.no_grad():
        maps = source_masks if source_masks.dtype == torch.bool else source_masks >= threshold
        maps = may_be_subject(maps, ignore)
        maps = maps.to(torch.float64 if source_masks.dtype == torch.float64 else torch.float32)
        # A product of {0,1} values is {0,1}: the transfer is already binary; the comparison
        # only turns it into bool.
        out = shape_transfer(target, sources, maps, roi, method=method, tolerance_px=tolerance_px,
                             max_memory_bytes=max_memory_bytes, robust=robust)
    return out >= 0.5
