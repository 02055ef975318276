"""What a view's classes say about each class in another view: the per-class "may be k" maps.

A rig of K >= 2 subject classes labels each pixel with the class its ray hits FIRST (a class
map, crossview/classes.py). That is the *visible* class, not the class's silhouette: where
subject j stands in front of subject k, the pixel says j although k's silhouette covers it too.
So the visible k-mask of a source view is no upper bound of k's silhouette there, and carving k
with it alone cuts away every part of k hidden behind another subject in that source
(tests/crossview/geometry/test_class_bounds.py builds such a scene and shows the cut).

What a source pixel does rule out for class k, exactly:

- background (class 0): the ray meets no subject inside the ROI at all (the same assumption as
  one class: nothing but subjects stands in front of a subject), so no point of it is k;
- any subject class j (k itself or another): the ray meets j first; what lies behind is unseen,
  and may be k;
- an ignored pixel: unknown, may be anything.

So the source map "may be k" is the union of every subject class (and the ignored pixels), the
same map for every k, and the transfer and the hull of class k are those of the union: on exact
class maps they hold k's silhouette in the target, hence its visible k-mask, at every pixel.
Nothing tighter holds from class maps alone: a subject hidden behind another in a source leaves
no trace of its own there. docs/multiclass.md writes the argument out.

For beliefs the same reading gives ``P(may be k) = sum_{j >= 1} P_j = 1 - P_background``.
:func:`subject_probability` is that map; for one class (two outputs) it is the foreground
channel itself, bit for bit the map a one-class run has always transferred.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from crossview.geometry.camera import Camera
from crossview.geometry.transfer import shape_transfer


def subject_probability(class_probs: Tensor) -> Tensor:
    """``(..., K+1, H, W)`` class probabilities (channel 0 background) -> ``(..., H, W)``: the
    probability that the pixel's ray meets some subject, ``sum_{k >= 1} P_k`` (cut to 1 where
    float rounding carries it an ulp above).

    Two channels (one class) return channel 1 itself: today's foreground, unchanged."""
    if class_probs.dim() < 3 or class_probs.shape[-3] < 2:
        raise ValueError(f"class_probs: expected (..., K+1, H, W) with K >= 1, got {tuple(class_probs.shape)}")
    if class_probs.shape[-3] == 2:
        return class_probs[..., 1, :, :]
    total = class_probs[..., 1:, :, :].sum(dim=-3)
    # The sum of a float softmax's subject channels rounds above 1 by an ulp where the background
    # is near 0; a map above 1 turns off the compiled search's exact early exit (transfer/compiled.py,
    # ``capped``). Cut to 1 by subtracting a constant (s - (s - 1) is exactly 1 for s just above 1,
    # and s - 0 is s), so the value is a probability and the gradient stays the sum's.
    return total - (total - 1).clamp(min=0).detach()


def may_be_class_labels(labels: Tensor, num_classes: int, ignore: Tensor | None = None) -> Tensor:
    """``(..., H, W)`` class ids (0 background, 1..K) -> ``(..., K, H, W)`` bool: where each class
    may be, as a transfer or hull source (module docstring): any subject class, or ignored."""
    subject = labels > 0
    if ignore is not None:
        subject = subject | ignore.to(subject.device)
    return subject.unsqueeze(-3).expand(*subject.shape[:-2], num_classes, *subject.shape[-2:])


def may_be_class_probs(class_probs: Tensor) -> Tensor:
    """``(..., K+1, H, W)`` probabilities -> ``(..., K, H, W)``: ``P(may be k)`` for each class k,
    ``1 - P_background`` (as :func:`subject_probability`) for every k."""
    subject = subject_probability(class_probs)
    k = class_probs.shape[-3] - 1
    return subject.unsqueeze(-3).expand(*subject.shape[:-2], k, *subject.shape[-2:])


def visible_class_maps(labels: Tensor, num_classes: int) -> Tensor:
    """``(..., K, H, W)`` bool: each class's VISIBLE pixels (``labels == k``). Not a valid source
    map under occlusion (the tests show it carves the truth); for metrics and for showing why."""
    ids = torch.arange(1, num_classes + 1, device=labels.device).reshape(num_classes, 1, 1)
    return labels.unsqueeze(-3) == ids


def class_transfer(target: Camera, sources: Sequence[Camera], source_maps: Tensor, roi, **transfer) -> Tensor:
    """The shape transfer of each class: ``source_maps`` ``(n, K, H, W)`` (per class, e.g.
    :func:`may_be_class_labels` or :func:`may_be_class_probs`) -> ``(K, H_t, W_t)``.

    ``transfer``: shape_transfer's keywords (method, tolerance_px, robust, ...). With the
    "may be k" maps of this module every class's map is the same, so training transfers the
    union once (:func:`subject_probability`); this per-class form states and tests the bound."""
    if source_maps.dim() != 4 or source_maps.shape[0] != len(sources):
        raise ValueError(f"source_maps: expected (n={len(sources)}, K, H, W), got {tuple(source_maps.shape)}")
    maps = source_maps if source_maps.is_floating_point() else source_maps.to(torch.float64)
    return torch.stack([shape_transfer(target, sources, maps[:, k], roi, **transfer)
                        for k in range(maps.shape[1])])
