"""The prior z_hat of L_P: the binary visual hull of every unlabeled view (paper Eq. sfs).

A frame with two or more labeled views takes the hull of its labeled masks. A frame with fewer
needs the paper's "Bootstrapping Prior": a ``no_aug`` model is trained first and the hull is
built from every other view, labeled views by their masks, the others by that model's
thresholded predictions. Training that model is a step of its own, before the run
(crossview.train.loop.prepare_priors); this module only turns predictions into hulls.
"""
from __future__ import annotations

import math
from typing import Callable

import torch

from crossview.geometry.hull import binary_hull
from crossview.geometry.transfer import dilate_maps
from crossview.train.data import MultiviewData
from crossview.train.evaluate import predict_probs
from crossview.train.method import Transfer, View


def frames_to_bootstrap(labeled: torch.Tensor) -> list[int]:
    """Frames (indices) with fewer than two labeled views: their prior needs a bootstrap model.

    labeled: (F, C) bool.
    """
    return [f for f in range(labeled.shape[0]) if int(labeled[f].sum()) < 2]


def bootstrap_spec(spec):
    """The spec of the bootstrap model: ``spec`` as ``no_aug`` for ``bootstrap_iterations_resolved``
    iterations, with no evaluation, recording or checkpoint of its own."""
    return spec.model_copy(update={
        "method": "no_aug", "iterations": spec.bootstrap_iterations_resolved,
        "eval_interval": 10**9, "log_interval": 10**9, "checkpoint_interval": 10**9})


def thresholded_predictions(model: torch.nn.Module, data: MultiviewData, frames: list[int], device,
                            threshold: float) -> dict[View, torch.Tensor]:
    """``P > threshold`` of ``model`` for every view of ``frames``, (S, S) bool each."""
    C = data.labeled.shape[1]
    views = [(f, c) for f in frames for c in range(C)]
    probs = predict_probs(model, data, views, device)
    return {v: (p > threshold) for v, p in zip(views, probs)}


def prior_robust_k(rule, transfer_robust, sources: int) -> int:
    """How many of a prior hull's ``sources`` sources to leave out at each point (spec
    ``prior_robust``): "transfer" the transfer's count (0 for its per-view rule, whose left-out
    cameras the transfer already carries), an int itself, "half" ``(sources - 1) // 2``. "auto"
    is resolved per frame before this (auto_prior_k)."""
    if rule == "auto":
        raise ValueError("prior_robust 'auto' is resolved per frame by auto_prior_k, not here")
    if rule == "transfer":
        return transfer_robust if isinstance(transfer_robust, int) else 0
    if rule == "half":
        return max(0, (sources - 1) // 2)
    return int(rule)


def auto_prior_k(data: MultiviewData, frame: int, transfer: Transfer) -> int:
    """prior_robust "auto" on ``frame``: the fewest sources k, 0 to (n - 1) // 2 of its n labeled
    views, whose leaving out at each point lets every labeled mask pass crossview check against
    the other labeled masks' hull (cover >= DEFAULT_THRESHOLD of its core; an empty mask passes),
    in the training crops, with the transfer's method and tolerance; (n - 1) // 2 ("half") when
    no k does. The masks themselves measure the rig's calibration: on an exact rig every mask
    lies inside the others' exact hull (the transfer is an upper bound), so k = 0 and the prior
    is the exact one, bit for bit. Fewer than 3 labeled views: 0 (two masks that disagree do not
    say which is wrong, and (2 - 1) // 2 is 0)."""
    from crossview.check import check_rig
    from crossview.train.method import check_inputs

    n = int(data.labeled[frame].sum())
    most = max(0, (n - 1) // 2)
    if n < 3:
        return 0
    cameras, masks, in_image = check_inputs(data, frame)
    for k in range(most):
        checks = check_rig(cameras, masks, data.roi.as_tuple(), method=transfer.method,
                           tolerance_px=transfer.tolerance_px, robust=k, find_culprits=False, in_image=in_image)
        if all(c.passed or math.isnan(c.cover) for c in checks):
            return k
    return most


def hull_priors(data: MultiviewData, predicted: dict[View, torch.Tensor] | None, *, threshold: float,
                transfer: Transfer, margin_px: float = 0.0, robust_rule="transfer") -> torch.Tensor:
    """Binary-hull prior z_hat (Eq. sfs) for every unlabeled view, (F, C, S, S) bool.

    Frames with >= 2 labeled views: the hull of their labeled masks. Frames with fewer: the hull
    of every other view, labeled ones by their masks, the others by ``predicted`` (a bootstrap
    model's thresholded predictions, thresholded_predictions); without ``predicted`` their prior
    stays all-ones (no evidence, no constraint). ``transfer.tolerance_px`` widens the hull as it
    widens L_S's transfer: both absorb the same calibration error. A source's crop padding
    beyond its image is no evidence (MultiviewData.source_evidence): it carves nothing, nor does
    a labeled source's ignored pixel (MultiviewData.label_beliefs: it may be subject). Labeled
    views keep all-ones (they take L_L, never L_P).
    """
    F, C = data.labeled.shape
    priors = torch.ones((F, C, data.size, data.size), dtype=torch.bool)
    roi = data.roi.as_tuple()
    for f in range(F):
        labeled = [c for c in range(C) if data.labeled[f, c]]
        rule = robust_rule
        if rule == "auto":  # the labeled hull's k from the masks; a bootstrap hull keeps the transfer's
            rule = auto_prior_k(data, f, transfer) if len(labeled) >= 2 else "transfer"
        for c in range(C):
            if data.labeled[f, c]:
                continue
            if len(labeled) >= 2:
                sources = labeled
                maps = data.label_beliefs(f, sources)  # an ignored pixel may be subject: not carved
            elif predicted is not None:
                sources = [s for s in range(C) if s != c]
                maps = torch.stack([data.label_beliefs(f, s) if data.labeled[f, s] else predicted[(f, s)]
                                    for s in sources])
            else:
                continue  # no evidence: the prior stays all-ones (no constraint)
            maps = transfer.evidence(data, sources, maps)  # padding carves nothing, nor a view left out
            hull = binary_hull(data.cameras[c], [data.cameras[s] for s in sources], maps.to(torch.float32),
                               roi, threshold=threshold, method=transfer.method,
                               tolerance_px=transfer.tolerance_px,
                               robust=prior_robust_k(rule, transfer.robust, len(sources)))
            priors[f, c] = hull.cpu() > 0.5
    if margin_px > 0:
        # Not penalised within the margin of the hull, in the view's own pixels: a smooth network
        # cannot follow a hull that hugs the subject, and L_P right outside it pushes the
        # subject's own edge down too (docs/tuning.md).
        unlabeled = ~data.labeled
        wide = dilate_maps(priors[unlabeled][None].to(torch.float32), margin_px)[0] > 0.5
        priors[unlabeled] = wide
    return priors


def compute_priors(data: MultiviewData, spec, device,
                   bootstrap: Callable[[], torch.nn.Module] | None) -> torch.Tensor:
    """hull_priors with ``spec``'s settings; ``bootstrap`` returns the bootstrap model and is
    called only if some frame needs it (None: those frames keep the all-ones prior).

    The spec-level form the diagnosis benchmarks use; a run prepares its priors with
    crossview.train.loop.prepare_priors.
    """
    frames = frames_to_bootstrap(data.labeled)
    predicted = None
    if frames and bootstrap is not None:
        predicted = thresholded_predictions(bootstrap(), data, frames, device, spec.prior_threshold)
    return hull_priors(data, predicted, threshold=spec.prior_threshold, transfer=Transfer.of(spec, data),
                       margin_px=spec.prior_margin_px, robust_rule=spec.prior_robust)
