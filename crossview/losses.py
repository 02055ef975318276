"""The three loss terms of the paper's objective (Eq. final):

    minimize_w  L_L + lambda_s L_S + lambda_p L_P

All three are pure, batched functions over maps shaped ``(..., H, W)``. The paper writes each
as a *sum* over pixels (and over images); here the default is the *mean* over the pixels that
count, so that the weights lambda_s and lambda_p do not depend on the input resolution or the
batch size. ``reduction="sum"`` gives the paper's sum (``sum == mean * count``) and
``reduction="none"`` the per-pixel map (zero where ``valid`` is false).

Every function takes an optional ``valid`` mask (bool, broadcastable to the per-pixel shape):
pixels where it is false contribute nothing and are not counted by the mean. A mean over zero
valid pixels is 0 (with a gradient of 0), never NaN: a batch whose target views all fell
outside the ROI must not poison the optimiser.

Several classes (a rig of K >= 2 subject classes, docs/multiclass.md): L_L is the (K+1)-class
cross-entropy; L_S and L_P of class k are ``(1 - bound_k) P_k`` with every class's bound the
union's (crossview.geometry.class_bounds: behind any subject another may hide), so their sum over
the classes is the one-class term of the subject probability ``sum_k P_k``: the loop passes that
map to :func:`cross_view_loss` and :func:`prior_loss` unchanged (tests/crossview/test_losses.py
holds the identity).

Inputs are checked for shape and dtype on entry, with errors naming the argument. Half-precision
inputs (a network under autocast, crossview/precision.py) are computed in float32 with autocast
off: the bound's ``1 - P_hat`` and a mean over tens of thousands of pixels lose what a float16
mantissa cannot hold. Values are not scanned (a finiteness check costs a device synchronisation per call); probabilities in
[0, 1] are the caller's business.
"""
from __future__ import annotations

import math

from typing import Literal

import torch
import torch.nn.functional as F

from crossview.precision import as_float32, full_precision

Reduction = Literal["mean", "sum", "none"]
REDUCTIONS = ("mean", "sum", "none")


def labeled_loss(
    logits: torch.Tensor,
    labels: torch.Tensor,
    valid: torch.Tensor | None = None,
    reduction: Reduction = "mean",
    foreground_weight: float = 1.0,
) -> torch.Tensor:
    """L_L: pixelwise cross-entropy of the labeled views (paper Eq. for L_L).

    The paper writes ``L_L = - sum_j sum_x y_j(x) log phi(I_j)|_x``, i.e. only the log
    probability of the foreground at foreground pixels. Taken literally that term is minimised
    by predicting foreground everywhere; we read it, as is standard, as the 2-class
    cross-entropy ``- [y log phi_fg + (1 - y) log phi_bg]``, which is the paper's term summed
    over both classes (the log probability of the *true* class at every pixel).

    With K >= 2 subject classes it is the (K+1)-class cross-entropy of the class map.

    Args:
        logits: ``(B, K+1, H, W)`` float, channel 0 background, channel k class k (K = 1: channel
            1 foreground).
        labels: ``(B, H, W)`` long or bool class ids, 0 = background, 1..K (1 = foreground).
        valid: optional bool mask broadcastable to ``(B, H, W)``.
        reduction: ``"mean"`` over valid pixels (default), ``"sum"`` (the paper's), ``"none"``.
        foreground_weight: factor on the loss of foreground pixels (1 = the paper's plain
            cross-entropy), on every subject class. A subject covering a few percent of a crop otherwise lets a network
            trained from scratch settle on "all background" for hundreds of iterations.

    Returns:
        A scalar, or ``(B, H, W)`` for ``reduction="none"``.
    """
    _check_reduction(reduction)
    _check_float("logits", logits)
    if not (foreground_weight > 0 and math.isfinite(foreground_weight)):
        raise ValueError(f"labeled_loss: 'foreground_weight' must be a positive number, got {foreground_weight!r}")
    if logits.dim() != 4 or logits.shape[1] < 2:
        raise ValueError(f"labeled_loss: 'logits' must be (B, K+1, H, W) with K >= 1, got {tuple(logits.shape)}")
    expected = (logits.shape[0],) + tuple(logits.shape[2:])
    if tuple(labels.shape) != expected:
        raise ValueError(
            f"labeled_loss: 'labels' must be (B, H, W) = {expected} to match 'logits', got {tuple(labels.shape)}"
        )
    if labels.dtype == torch.bool or labels.dtype == torch.uint8:
        labels = labels.long()
    elif labels.dtype != torch.long:
        raise ValueError(f"labeled_loss: 'labels' must be long or bool, got {labels.dtype}")
    with full_precision(logits):
        per_pixel = F.cross_entropy(as_float32(logits), labels, reduction="none")
        if foreground_weight != 1.0:
            per_pixel = per_pixel * torch.where(labels > 0, foreground_weight, 1.0).to(per_pixel.dtype)
        return _reduce(per_pixel, valid, reduction, "labeled_loss")


def cross_view_loss(p_target: torch.Tensor, p_transferred: torch.Tensor, valid: torch.Tensor | None = None,
                    reduction: Reduction = "mean") -> torch.Tensor:
    """L_S = D_S(P_t || P_hat_t) = sum_x (1 - P_hat_t(x)) P_t(x)  (paper Eq. entropy).

    The one-way relative cross-entropy: the transferred belief ``P_hat_t`` is an upper bound of
    the target's ``P_t``, so only foreground predicted where the transfer says "no" is penalised.
    Gradients flow into *both* arguments: through ``p_transferred`` they reach the source views,
    which is how an unlabeled view is supervised when it serves as a source (paper Sec. on the
    degenerate case: as a target alone, ``P_t = 0`` is the trivial global minimiser).

    Args:
        p_target: ``(..., H, W)`` foreground probability of the target view.
        p_transferred: same shape, the shape-transferred upper bound (Eq. maxpool).
        valid: optional bool mask broadcastable to that shape.
        reduction: ``"mean"`` (default), ``"sum"`` (the paper's), ``"none"``.
    """
    _check_reduction(reduction)
    _check_pair("cross_view_loss", "p_target", p_target, "p_transferred", p_transferred)
    return _outside_bound(p_target, p_transferred, valid, reduction, "cross_view_loss")


def prior_loss(p: torch.Tensor, z_hat: torch.Tensor, valid: torch.Tensor | None = None,
               reduction: Reduction = "mean") -> torch.Tensor:
    """L_P = sum_x (1 - z_hat(x)) P(x)  (paper Eq. prior), per unlabeled view.

    ``z_hat`` is the binary visual-hull prior (a superset of the true mask, paper Eq. sfs built
    from binarised labels or bootstrapped predictions), so like L_S this is one-way: foreground
    outside the hull is penalised, background inside it is not. ``z_hat`` is a constant target;
    no gradient is taken with respect to it.

    Args:
        p: ``(..., H, W)`` foreground probability of the unlabeled view.
        z_hat: same shape, binary (bool or float 0/1).
        valid: optional bool mask broadcastable to that shape.
        reduction: ``"mean"`` (default), ``"sum"`` (the paper's), ``"none"``.
    """
    _check_reduction(reduction)
    _check_float("p", p)
    if tuple(z_hat.shape) != tuple(p.shape):
        raise ValueError(f"prior_loss: 'z_hat' must have the shape of 'p' {tuple(p.shape)}, got {tuple(z_hat.shape)}")
    return _outside_bound(p, z_hat.detach().to(as_float32(p).dtype), valid, reduction, "prior_loss")


# --- helpers -------------------------------------------------------------------------------


def _check_reduction(reduction: str) -> None:
    if reduction not in REDUCTIONS:
        raise ValueError(f"'reduction' must be one of {REDUCTIONS}, got {reduction!r}")


def _check_float(name: str, x: torch.Tensor) -> None:
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name!r} must be a torch.Tensor, got {type(x).__name__}")
    if not x.is_floating_point():
        raise ValueError(f"{name!r} must be a floating-point tensor, got {x.dtype}")
    if x.dim() < 2:
        raise ValueError(f"{name!r} must be (..., H, W), got {tuple(x.shape)}")


def _check_pair(fn: str, name_a: str, a: torch.Tensor, name_b: str, b: torch.Tensor) -> None:
    _check_float(name_a, a)
    _check_float(name_b, b)
    if a.shape != b.shape:
        raise ValueError(f"{fn}: {name_b!r} must have the shape of {name_a!r} {tuple(a.shape)}, got {tuple(b.shape)}")


def _outside_bound(p: torch.Tensor, bound: torch.Tensor, valid, reduction: str, fn: str) -> torch.Tensor:
    """``(1 - bound) p`` per pixel, reduced: foreground of ``p`` where its upper bound says "no",
    the one form of L_S and L_P; float32 at least (half inputs are upcast, autocast is off)."""
    with full_precision(p, bound):
        p, bound = as_float32(p), as_float32(bound)
        return _reduce((1.0 - bound) * p, valid, reduction, fn)


def _reduce(per_pixel: torch.Tensor, valid: torch.Tensor | None, reduction: str, fn: str) -> torch.Tensor:
    if valid is not None:
        if valid.dtype != torch.bool:
            raise ValueError(f"{fn}: 'valid' must be a bool tensor, got {valid.dtype}")
        try:
            valid = torch.broadcast_to(valid, per_pixel.shape)
        except RuntimeError:
            raise ValueError(
                f"{fn}: 'valid' of shape {tuple(valid.shape)} does not broadcast to {tuple(per_pixel.shape)}"
            ) from None
        # where(), not multiplication: a NaN or inf at an invalid pixel must not leak through.
        per_pixel = torch.where(valid, per_pixel, torch.zeros((), dtype=per_pixel.dtype, device=per_pixel.device))
    if reduction == "none":
        return per_pixel
    total = per_pixel.sum()
    if reduction == "sum":
        return total
    count = per_pixel.numel() if valid is None else valid.sum()
    # clamp: zero valid pixels give 0 / 1 = 0, not NaN.
    return total / torch.clamp(torch.as_tensor(count, device=per_pixel.device, dtype=per_pixel.dtype), min=1)
