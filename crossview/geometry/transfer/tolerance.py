"""The calibration tolerance: source maps max-pooled over a disc before the transfer.

A point that projects within ``tolerance_px`` of a foreground pixel keeps its belief, which
absorbs calibration error (the paper's failure case on handheld social cameras) at the price of
a looser bound. The trainer uses the same dilation to widen priors (``prior_margin_px``).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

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
