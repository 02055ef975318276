"""Loss terms: hand-computed values, reductions, gradients, degenerate cases, input checks."""
from __future__ import annotations

import math

import pytest
import torch

from crossview.losses import cross_view_loss, labeled_loss, prior_loss


def _logits_from_probs(p_fg: torch.Tensor) -> torch.Tensor:
    """2-class logits (background 0, foreground log-odds) whose softmax foreground is p_fg."""
    return torch.stack([torch.zeros_like(p_fg), torch.log(p_fg / (1 - p_fg))], dim=1)


# --- values on tiny hand-computed inputs ---------------------------------------------------


def test_labeled_loss_is_minus_log_probability_of_true_class():
    p_fg = torch.tensor([[[0.9, 0.2], [0.5, 0.7]]], dtype=torch.float64)  # (1, 2, 2)
    labels = torch.tensor([[[1, 0], [1, 0]]])
    expected = [-math.log(0.9), -math.log(0.8), -math.log(0.5), -math.log(0.3)]
    logits = _logits_from_probs(p_fg)
    per_pixel = labeled_loss(logits, labels, reduction="none")
    assert per_pixel.shape == (1, 2, 2)
    torch.testing.assert_close(per_pixel.flatten(), torch.tensor(expected, dtype=torch.float64))
    torch.testing.assert_close(labeled_loss(logits, labels), torch.tensor(sum(expected) / 4, dtype=torch.float64))
    # bool labels mean the same thing.
    torch.testing.assert_close(labeled_loss(logits, labels.bool()), labeled_loss(logits, labels))


def test_cross_view_loss_value():
    p_t = torch.tensor([[0.8, 0.1], [0.6, 0.0]])
    p_hat = torch.tensor([[0.2, 1.0], [0.5, 0.3]])
    expected = 0.8 * 0.8 + 0.0 * 0.1 + 0.5 * 0.6 + 0.7 * 0.0
    torch.testing.assert_close(cross_view_loss(p_t, p_hat, reduction="sum"), torch.tensor(expected))
    torch.testing.assert_close(cross_view_loss(p_t, p_hat), torch.tensor(expected / 4))


def test_prior_loss_value():
    p = torch.tensor([[0.8, 0.1], [0.6, 0.4]])
    z_hat = torch.tensor([[0, 1], [1, 0]], dtype=torch.bool)
    torch.testing.assert_close(prior_loss(p, z_hat, reduction="sum"), torch.tensor(0.8 + 0.4))
    torch.testing.assert_close(prior_loss(p, z_hat.float()), torch.tensor((0.8 + 0.4) / 4))


# --- reductions and the valid mask ---------------------------------------------------------


@pytest.mark.parametrize("which", ["labeled", "cross", "prior"])
def test_sum_is_mean_times_count_with_and_without_valid(which):
    g = torch.Generator().manual_seed(0)
    shape = (3, 5, 7)
    valid = torch.rand(shape, generator=g) > 0.4
    if which == "labeled":
        args = (torch.randn(3, 2, 5, 7, generator=g), torch.randint(0, 2, shape, generator=g))
        fn = labeled_loss
    elif which == "cross":
        args = (torch.rand(shape, generator=g), torch.rand(shape, generator=g))
        fn = cross_view_loss
    else:
        args = (torch.rand(shape, generator=g), torch.rand(shape, generator=g) > 0.5)
        fn = prior_loss
    full = fn(*args, reduction="none")
    assert full.shape == shape
    torch.testing.assert_close(fn(*args, reduction="sum"), fn(*args, reduction="mean") * full.numel())
    torch.testing.assert_close(fn(*args, reduction="sum"), full.sum())
    count = int(valid.sum())
    masked_sum = fn(*args, valid=valid, reduction="sum")
    torch.testing.assert_close(masked_sum, fn(*args, valid=valid) * count)
    torch.testing.assert_close(masked_sum, full[valid].sum())
    assert torch.all(fn(*args, valid=valid, reduction="none")[~valid] == 0)


def test_valid_broadcasts_and_hides_nan_at_invalid_pixels():
    p_t = torch.rand(4, 3, 3)
    p_hat = torch.rand(4, 3, 3)
    p_t[:, 0, 0] = float("nan")
    valid = torch.ones(3, 3, dtype=torch.bool)  # one mask for the whole batch
    valid[0, 0] = False
    loss = cross_view_loss(p_t, p_hat, valid=valid)
    assert torch.isfinite(loss)
    keep = valid.expand(4, 3, 3)
    torch.testing.assert_close(loss, ((1 - p_hat) * p_t)[keep].mean())


def test_mean_over_no_valid_pixel_is_zero_not_nan():
    p = torch.rand(2, 4, 4, requires_grad=True)
    loss = prior_loss(p, torch.zeros(2, 4, 4), valid=torch.zeros(2, 4, 4, dtype=torch.bool))
    assert loss.item() == 0.0
    loss.backward()
    assert torch.all(p.grad == 0)


# --- gradients -----------------------------------------------------------------------------


def test_gradcheck_all_three_float64():
    g = torch.Generator().manual_seed(1)
    logits = torch.randn(2, 2, 3, 4, generator=g, dtype=torch.float64, requires_grad=True)
    labels = torch.randint(0, 2, (2, 3, 4), generator=g)
    valid = torch.rand(2, 3, 4, generator=g) > 0.3
    assert torch.autograd.gradcheck(lambda x: labeled_loss(x, labels, valid=valid), (logits,))

    p_t = torch.rand(2, 3, 4, generator=g, dtype=torch.float64, requires_grad=True)
    p_hat = torch.rand(2, 3, 4, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: cross_view_loss(a, b, valid=valid), (p_t, p_hat))

    z_hat = torch.rand(2, 3, 4, generator=g) > 0.5
    assert torch.autograd.gradcheck(lambda a: prior_loss(a, z_hat, reduction="sum"), (p_t,))


def test_cross_view_gradient_reaches_the_transferred_sources():
    # The transferred map is built from source views; its gradient is how an unlabeled source
    # is supervised. Model that with P_hat = P_s1 * P_s2 (the product of Eq. maxpool at one depth).
    p_t = torch.full((1, 2, 2), 0.9, requires_grad=True)
    p_s1 = torch.full((1, 2, 2), 0.5, requires_grad=True)
    p_s2 = torch.full((1, 2, 2), 0.4, requires_grad=True)
    cross_view_loss(p_t, p_s1 * p_s2, reduction="sum").backward()
    # dL/dP_s1 = -P_t * P_s2 < 0: the loss pushes the sources' foreground *up* where the target
    # believes foreground, the lower-bound role of the unlabeled view (paper Theorem 1).
    torch.testing.assert_close(p_s1.grad, torch.full((1, 2, 2), -0.9 * 0.4))
    torch.testing.assert_close(p_s2.grad, torch.full((1, 2, 2), -0.9 * 0.5))
    torch.testing.assert_close(p_t.grad, torch.full((1, 2, 2), 1 - 0.2))


def test_prior_loss_takes_no_gradient_through_z_hat():
    p = torch.rand(2, 2, requires_grad=True)
    z_hat = torch.rand(2, 2, requires_grad=True)
    prior_loss(p, z_hat).backward()
    assert z_hat.grad is None
    assert p.grad is not None


# --- degenerate cases (paper Sec. degenerate) ----------------------------------------------


def test_cross_view_loss_is_zero_when_transfer_allows_everything():
    p_t = torch.rand(3, 6, 6)
    assert cross_view_loss(p_t, torch.ones(3, 6, 6)).item() == 0.0
    assert prior_loss(p_t, torch.ones(3, 6, 6)).item() == 0.0


def test_trivial_minimiser_is_all_background():
    # As a target alone, P_t = 0 is the global minimiser: no P_t does better, whatever P_hat.
    g = torch.Generator().manual_seed(2)
    p_hat = torch.rand(2, 5, 5, generator=g)
    zero = cross_view_loss(torch.zeros(2, 5, 5), p_hat)
    assert zero.item() == 0.0
    for _ in range(5):
        assert cross_view_loss(torch.rand(2, 5, 5, generator=g), p_hat) >= zero
    # Gradient descent on P_t alone therefore drives it down everywhere P_hat < 1.
    p_t = torch.rand(2, 5, 5, generator=g, requires_grad=True)
    cross_view_loss(p_t, p_hat).backward()
    assert torch.all(p_t.grad >= 0)


# --- input checks --------------------------------------------------------------------------


def test_shapes_rejected_naming_the_argument():
    with pytest.raises(ValueError, match="'p_transferred'"):
        cross_view_loss(torch.rand(2, 4, 4), torch.rand(2, 4, 5))
    with pytest.raises(ValueError, match="'z_hat'"):
        prior_loss(torch.rand(2, 4, 4), torch.rand(4, 4))
    with pytest.raises(ValueError, match="'labels'"):
        labeled_loss(torch.rand(2, 2, 4, 4), torch.zeros(2, 4, 3, dtype=torch.long))
    with pytest.raises(ValueError, match="'logits'"):
        labeled_loss(torch.rand(2, 1, 4, 4), torch.zeros(2, 4, 4, dtype=torch.long))
    with pytest.raises(ValueError, match="'labels'"):
        labeled_loss(torch.rand(2, 2, 4, 4), torch.zeros(2, 4, 4))  # float labels
    with pytest.raises(ValueError, match="'valid'"):
        cross_view_loss(torch.rand(2, 4, 4), torch.rand(2, 4, 4), valid=torch.ones(3, 4, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="'valid'"):
        cross_view_loss(torch.rand(2, 4, 4), torch.rand(2, 4, 4), valid=torch.ones(2, 4, 4))
    with pytest.raises(ValueError, match="'p_target'"):
        cross_view_loss(torch.zeros(2, 4, 4, dtype=torch.long), torch.rand(2, 4, 4))
    with pytest.raises(ValueError, match="'reduction'"):
        prior_loss(torch.rand(4, 4), torch.rand(4, 4), reduction="avg")


def test_foreground_weight_scales_only_foreground_pixels():
    import torch

    from crossview.losses import labeled_loss

    logits = torch.randn(2, 2, 4, 5, dtype=torch.float64)
    labels = torch.rand(2, 4, 5) > 0.6
    plain = labeled_loss(logits, labels, reduction="none")
    weighted = labeled_loss(logits, labels, reduction="none", foreground_weight=4.0)
    assert torch.allclose(weighted[labels], 4.0 * plain[labels])
    assert torch.equal(weighted[~labels], plain[~labels])
    import pytest

    with pytest.raises(ValueError, match="foreground_weight"):
        labeled_loss(logits, labels, foreground_weight=0.0)


# --- several classes (docs/multiclass.md) ----------------------------------------------------


def test_labeled_loss_of_several_classes_is_minus_log_probability_of_the_true_class():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(2, 4, 3, 5, generator=g, dtype=torch.float64)  # background + 3 classes
    labels = torch.randint(0, 4, (2, 3, 5), generator=g)
    log_p = torch.log_softmax(logits, dim=1)
    expected = -log_p.gather(1, labels[:, None])[:, 0]
    torch.testing.assert_close(labeled_loss(logits, labels, reduction="none"), expected)
    # The subject weight falls on every subject class, never on the background.
    weighted = labeled_loss(logits, labels, reduction="none", foreground_weight=3.0)
    torch.testing.assert_close(weighted, torch.where(labels > 0, 3.0 * expected, expected))
    valid = labels != 2
    torch.testing.assert_close(labeled_loss(logits, labels, valid), expected[valid].mean())


def test_two_channel_logits_with_class_labels_are_the_one_class_loss():
    logits = torch.randn(2, 2, 4, 4, dtype=torch.float64)
    labels = torch.rand(2, 4, 4) > 0.5
    assert torch.equal(labeled_loss(logits, labels.long(), foreground_weight=2.0),
                       labeled_loss(logits, labels, foreground_weight=2.0))


def test_per_class_bound_terms_sum_to_the_term_of_the_subject_probability():
    """L_S (and L_P) of class k is (1 - bound) P_k with one bound for every class
    (crossview.geometry.class_bounds): their sum over k is the term of sum_k P_k, the form the
    loop computes. Holds for every reduction, with and without valid pixels."""
    from crossview.geometry.class_bounds import subject_probability

    g = torch.Generator().manual_seed(3)
    probs = torch.softmax(torch.randn(3, 4, 6, 6, generator=g, dtype=torch.float64), dim=1)
    bound = torch.rand(3, 6, 6, generator=g, dtype=torch.float64)
    hull = torch.rand(3, 6, 6, generator=g) > 0.4
    valid = torch.rand(3, 6, 6, generator=g) > 0.2
    for reduction in ("sum", "mean", "none"):
        per_class = sum(cross_view_loss(probs[:, k], bound, valid, reduction) for k in range(1, 4))
        torch.testing.assert_close(per_class, cross_view_loss(subject_probability(probs), bound, valid, reduction))
        per_class = sum(prior_loss(probs[:, k], hull, valid, reduction) for k in range(1, 4))
        torch.testing.assert_close(per_class, prior_loss(subject_probability(probs), hull, valid, reduction))
