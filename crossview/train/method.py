"""The three methods' parts the loop calls: which views each step trains on, L_P and L_S.

Paper Eq. (1): minimize L_L + lambda_s L_S + lambda_p L_P.

- ``no_aug``: L_L on labeled views only.
- ``prior``: adds L_P, the binary-hull prior (crossview.train.prior), on ``3 x triplet_batch``
  unlabeled views.
- ``cross``: adds L_P and L_S on ``triplet_batch`` triplets of views of one frame, each view the
  target of the other two (paper, triplet network).

How L_S is formed is a :class:`~crossview.train.spec.CrossSupervision`: which triplets are
drawn, how labeled views enter as beliefs, and what bounds an unlabeled target. Every function
here takes the values it needs, not the spec; the shape transfer's settings travel together as
one :class:`Transfer`, which L_S, the prior and the recordings share.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from crossview.geometry.transfer import leave_out_sources, shape_transfer_many
from crossview.losses import cross_view_loss, prior_loss
from crossview.train.data import MultiviewData
from crossview.train.spec import CrossSupervision

View = tuple[int, int]          # (frame index, camera index)
Triplet = list[View]            # three views of one frame, distinct cameras


@dataclass(frozen=True)
class Transfer:
    """How beliefs move between views: shape_transfer's ``method`` and ``tolerance_px``
    (docs/transfer.md; the spec's ``transfer_method`` and ``tolerance_px``)."""

    method: str = "direct"
    tolerance_px: float = 0.0
    robust: int = 0  # shape_transfer's robust: leave out the k most carving sources at each point
    # The per-view rule (spec transfer_robust "views"): camera indices whose maps carve nothing.
    left_out: frozenset[int] = frozenset()

    @classmethod
    def of(cls, spec, data: MultiviewData | None = None) -> "Transfer":
        """The spec's transfer; with ``transfer_robust="views"`` the cameras it leaves out are
        found in ``data`` (flagged_cameras), which must then be given."""
        if spec.transfer_robust == "views":
            if data is None:
                raise ValueError("transfer_robust 'views': the cameras left out are found in the run's data; pass it")
            exact = cls(method=spec.transfer_method, tolerance_px=spec.tolerance_px)
            return cls(method=exact.method, tolerance_px=exact.tolerance_px, left_out=flagged_cameras(data, exact))
        return cls(method=spec.transfer_method, tolerance_px=spec.tolerance_px, robust=spec.transfer_robust)

    def evidence(self, data: MultiviewData, cameras, maps: torch.Tensor) -> torch.Tensor:
        """``maps`` (..., n, S, S) of ``cameras`` (n indices) as sources: 1 on a crop's padding
        (MultiviewData.source_evidence) and, for the cameras left out, everywhere."""
        maps = data.source_evidence(cameras, maps)
        if self.left_out:
            maps = leave_out_sources(maps, [c in self.left_out for c in cameras])
        return maps


def flagged_cameras(data: MultiviewData, transfer: Transfer) -> frozenset[int]:
    """The cameras the per-view rule leaves out: crossview.check.flag_views on each frame's
    labeled views, in the training crops (padding no evidence), with ``transfer``'s method and
    tolerance; the union over frames (a camera's calibration is the same in every frame).

    Only labeled views have a mask to check, so only they can be flagged, and a frame needs three
    labeled views (two that disagree do not say which is wrong). Run once, before training.
    """
    from crossview.check import flag_views

    out: set[int] = set()
    for f in range(data.labeled.shape[0]):
        labeled = [int(c) for c in torch.nonzero(data.labeled[f]).squeeze(1)]
        if len(labeled) < 3:
            continue
        names = {data.cameras[c].name: c for c in labeled}
        cameras, masks, in_image = check_inputs(data, f)
        flagged = flag_views(cameras, masks, data.roi.as_tuple(),
                             method=transfer.method, tolerance_px=transfer.tolerance_px, in_image=in_image)
        out.update(names[name] for name in flagged)
    return frozenset(out)


def check_inputs(data: MultiviewData, frame: int):
    """(cameras, masks, in_image) of ``frame``'s labeled views in the training crops, as
    crossview.check takes them: the per-view rule's and the prior's "auto" rule's one reading.

    The check's in_image means "carves as a source, counts in a target": crop padding does
    neither, and nor does an ignored pixel (docs/training.md "Ignored pixels")."""
    labeled = [int(c) for c in torch.nonzero(data.labeled[frame]).squeeze(1)]
    names = [data.cameras[c].name for c in labeled]
    masks = {n: data.label_masks[frame, c].numpy() for n, c in zip(names, labeled)}
    in_image = None if data.in_image is None else {n: data.in_image[c].numpy() for n, c in zip(names, labeled)}
    if data.label_ignore is not None:
        in_image = {n: ~data.label_ignore[frame, c].numpy() & (True if in_image is None else in_image[n])
                    for n, c in zip(names, labeled)}
    return [data.cameras[c] for c in labeled], masks, in_image


def uses_prior(method: str) -> bool:
    """Whether ``method`` trains with L_P, so that its run needs priors (prepare_priors)."""
    return method in ("prior", "cross")


# --------------------------------------------------------------------------- sampling
def sample_triplets(data: MultiviewData, rng: np.random.Generator, count: int,
                    min_labeled: int = 0) -> list[Triplet]:
    """``count`` triplets of distinct cameras, each of one random frame.

    ``min_labeled`` views of each triplet are drawn from the frame's labeled cameras (0: labeled
    or not, uniformly, as the paper describes; CrossSupervision.labeled_per_triplet). A labeled
    view in a triplet gives its unlabeled sources the lower bound of the degenerate-case analysis.
    """
    F, C = data.labeled.shape
    frames = [f for f in range(F) if int(data.labeled[f].sum()) >= min_labeled]
    if not frames:
        raise ValueError(f"cross_supervision.labeled_per_triplet: no frame has {min_labeled} labeled views")
    out = []
    for _ in range(count):
        f = frames[int(rng.integers(len(frames)))]
        if min_labeled == 0:
            cams = [int(c) for c in rng.choice(C, size=3, replace=False)]
        else:
            labeled = np.flatnonzero(data.labeled[f].numpy())
            first = [int(c) for c in rng.choice(labeled, size=min_labeled, replace=False)]
            rest = [c for c in range(C) if c not in first]
            cams = first + [int(c) for c in rng.choice(rest, size=3 - min_labeled, replace=False)]
        out.append([(f, c) for c in cams])
    return out


def sample_branch_views(method: str, data: MultiviewData, rng: np.random.Generator, *, triplet_batch: int,
                        labeled_per_triplet: int) -> tuple[list[View], list[Triplet] | None]:
    """The views of the second Siamese branch, and the triplets they form (``cross`` only).

    ``cross``: ``triplet_batch`` triplets, their views in order; ``prior``: ``3 x triplet_batch``
    unlabeled views (none when every view is labeled); ``no_aug``: none.
    """
    if method == "cross":
        triplets = sample_triplets(data, rng, triplet_batch, labeled_per_triplet)
        return [v for t in triplets for v in t], triplets
    unlabeled = data.unlabeled_views()
    if method == "prior" and unlabeled:
        return [unlabeled[i] for i in rng.integers(len(unlabeled), size=3 * triplet_batch)], None
    return [], None


def branch_forwarded(data: MultiviewData, views: list[View], triplets: list[Triplet] | None,
                     choice: CrossSupervision) -> list[int]:
    """The positions in the branch's ``views`` whose images go through the network this step.

    Every view, except with ``choice.forward_labeled`` False on a triplet branch: a labeled view
    of a triplet then enters L_S as its mask and has no L_P, so its prediction would be read by
    nothing but batch norm's statistics (CrossSupervision.forward_labeled).
    """
    if triplets is None or choice.forward_labeled:
        return list(range(len(views)))
    return [i for i, (f, c) in enumerate(views) if not bool(data.labeled[f, c])]


def branch_logits(model: torch.nn.Module, images: torch.Tensor, forwarded: list[int], *,
                  like: torch.Tensor) -> torch.Tensor:
    """The branch's logits, one per image: the network's for ``forwarded`` (one pass, so batch
    norm sees them as one batch), zeros that carry no gradient for the others. ``like`` (the
    supervised pass's logits) gives their shape and type when nothing is forwarded: a triplet may
    be labeled throughout, and batch norm cannot normalise an empty batch."""
    if len(forwarded) == len(images):
        return model(images)
    zeros = like.new_zeros((len(images), *like.shape[1:]))
    if not forwarded:
        return zeros
    seen = model(images[forwarded])
    index = torch.tensor(forwarded, dtype=torch.long, device=seen.device)
    return zeros.to(seen.dtype).index_copy(0, index, seen)


# --------------------------------------------------------------------------- L_P
def prior_term(probs: torch.Tensor, views: list[View], labeled: torch.Tensor,
               priors: torch.Tensor) -> torch.Tensor | None:
    """L_P = mean (1 - z_hat) P over the unlabeled ones among ``views`` (labeled views have L_L).

    probs: (V, S, S) foreground probabilities of ``views``; labeled: (F, C) bool; priors:
    (F, C, S, S) bool. None when every view is labeled (the term is then absent, not 0).
    """
    idx_f = torch.tensor([v[0] for v in views])
    idx_c = torch.tensor([v[1] for v in views])
    is_unlabeled = ~labeled[idx_f, idx_c]
    if not bool(is_unlabeled.any()):
        return None
    sel = torch.nonzero(is_unlabeled).squeeze(1)
    z_hat = priors[idx_f[sel], idx_c[sel]].to(device=probs.device, dtype=probs.dtype)
    return prior_loss(probs[sel.to(probs.device)], z_hat)


# --------------------------------------------------------------------------- L_S
def transfer_triplets(data: MultiviewData, triplets: list[Triplet], probs: torch.Tensor,
                      transfer: Transfer, wanted: list[torch.Tensor | None] | None = None) -> torch.Tensor:
    """Each view of a triplet is the target of the other two (paper, triplet network).

    probs: (T, 3, S, S) beliefs of the triplets' views, with gradients. Returns (T, 3, S, S)
    transferred upper bounds, differentiable w.r.t. every source. All 3T transfers run as one
    search (shape_transfer_many), which pays the per-call cost once. ``wanted``: per target (3T,
    triplet after triplet), the (S, S) pixels to search or None (all); the others hold 1.
    """
    jobs = []
    for k, triplet in enumerate(triplets):
        for t in range(3):
            src = [s for s in range(3) if s != t]
            cams = [triplet[s][1] for s in src]
            # The sources' padding beyond their images is no evidence (docs/architecture.md): 1 there.
            jobs.append((data.cameras[triplet[t][1]], [data.cameras[s] for s in cams],
                         transfer.evidence(data, cams, probs[k, src])))
    upper = shape_transfer_many(jobs, data.roi.as_tuple(), method=transfer.method,
                                tolerance_px=transfer.tolerance_px, robust=transfer.robust, wanted=wanted)
    return torch.stack(upper).reshape(probs.shape)


def read_pixels(beliefs: torch.Tensor, in_label: torch.Tensor, choice: CrossSupervision) -> list[torch.Tensor | None]:
    """Per target of the triplets (3T, in order), the pixels whose bound L_S reads, or None (all).

    L_S sums (1 - bound) x belief. A labeled target whose belief is its mask has belief 0 outside
    the mask (and 1 at its ignored pixels), so there the term is 0 whatever the bound, and so is
    its gradient: those rays need no search (shape_transfer_many's ``wanted``: 1 there). An
    unlabeled target's belief is a prediction, above 0 everywhere: every pixel is read.
    """
    if choice.labeled_belief != "mask":
        return [None] * beliefs.shape[0] * beliefs.shape[1]
    flat_beliefs = beliefs.detach().reshape(-1, *beliefs.shape[-2:])
    return [(b > 0).cpu() if bool(labeled) else None for b, labeled in zip(flat_beliefs, in_label.reshape(-1))]


def labeled_in_triplets(data: MultiviewData, triplets: list[Triplet]) -> torch.Tensor:
    """(T, 3) bool: which views of each triplet have a training mask."""
    return torch.tensor([[bool(data.labeled[f, c]) for f, c in t] for t in triplets])


def triplet_bounds(data: MultiviewData, triplets: list[Triplet], probs: torch.Tensor, choice: CrossSupervision, *,
                   threshold: float, transfer: Transfer,
                   only_read: bool = True) -> tuple[torch.Tensor, torch.Tensor, float]:
    """The beliefs and upper bounds L_S compares, and the seconds the transfer's forward took.

    probs: (T, 3, S, S) the triplets' predicted foreground probabilities, with gradients.
    ``choice.labeled_belief`` says what a labeled view's belief is, ``choice.unlabeled_bound``
    what bounds an unlabeled target and whether it raises its sources through that bound; a
    binary bound thresholds the sources at ``threshold`` (the prior's ``prior_threshold``).
    ``only_read``: search only the pixels L_S reads (:func:`read_pixels`; the bound is 1 at the
    others, where L_S multiplies it by 0): the same loss and gradients, bitwise (tests compare).
    """
    views_f = torch.tensor([f for t in triplets for f, _ in t])
    views_c = torch.tensor([c for t in triplets for _, c in t])
    in_label = labeled_in_triplets(data, triplets).reshape(len(triplets), 3, 1, 1).to(probs.device)
    if choice.labeled_belief == "mask":
        # As a source, an ignored pixel of a label may be subject (1): the bound stays an upper bound.
        masks = data.label_beliefs(views_f, views_c).to(device=probs.device, dtype=probs.dtype)
        probs = torch.where(in_label, masks.reshape(probs.shape), probs)
    started = time.perf_counter()
    wanted = read_pixels(probs, in_label, choice) if only_read else None
    upper = transfer_triplets(data, triplets, probs, transfer, wanted)
    seconds = time.perf_counter() - started
    if choice.unlabeled_bound == "binary":
        # Thresholding commutes with the transfer's max and min, so this is the binary hull of
        # the thresholded sources (Eq. sfs) without a second search.
        upper = torch.where(in_label, upper, (upper.detach() > threshold).to(upper.dtype))
    elif choice.unlabeled_bound == "soft":
        # The bound still limits an unlabeled target, but its own (possibly wrong) foreground
        # cannot pull its sources up: that would feed a false positive back into other views.
        upper = torch.where(in_label, upper, upper.detach())
    return probs, upper, seconds


def triplet_cross_loss(data: MultiviewData, triplets: list[Triplet], probs: torch.Tensor, choice: CrossSupervision, *,
                       threshold: float, transfer: Transfer, only_read: bool = True) -> tuple[torch.Tensor, float]:
    """L_S = mean (1 - P_hat) P of a batch of triplets (see triplet_bounds), and the seconds
    its transfer's forward took."""
    beliefs, upper, seconds = triplet_bounds(data, triplets, probs, choice, threshold=threshold, transfer=transfer,
                                             only_read=only_read)
    return cross_view_loss(beliefs, upper, triplet_counted(data, triplets, choice, beliefs.device)), seconds


def triplet_counted(data: MultiviewData, triplets: list[Triplet], choice: CrossSupervision,
                    device) -> torch.Tensor | None:
    """(T, 3, S, S) bool: the pixels L_S counts, or None (all of them: no label has ignored pixels).

    A labeled target whose belief is its mask holds 1 at its ignored pixels (label_beliefs):
    counted, L_S would push its sources up where nobody knows the subject. Those pixels are left
    out; a target whose belief is a prediction is counted everywhere, as any unlabeled view."""
    if data.label_ignore is None or choice.labeled_belief != "mask":
        return None
    views_f = torch.tensor([f for t in triplets for f, _ in t])
    views_c = torch.tensor([c for t in triplets for _, c in t])
    in_label = labeled_in_triplets(data, triplets).reshape(-1, 1, 1)
    ignored = data.label_ignore[views_f, views_c] & in_label
    return (~ignored).reshape(len(triplets), 3, data.size, data.size).to(device)
