"""The method's parts: which views a step trains on, L_P on unlabeled views, and how L_S is
formed from each CrossSupervision choice."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from crossview.geometry.transfer import shape_transfer_many
from crossview.losses import cross_view_loss, prior_loss
from crossview.train.method import (Transfer, prior_term, sample_branch_views, sample_triplets, transfer_triplets,
                                    triplet_bounds, triplet_cross_loss, uses_prior)
from crossview.train.spec import CrossSupervision
from tests.crossview.train.runs import load, tiny_spec

PAPER = CrossSupervision.named("paper")
TUNED = CrossSupervision()
EXACT = Transfer()  # direct, no tolerance: the trainer's default


def test_triplets_can_be_required_to_contain_labeled_views(rig_dir):
    data, _ = load(tiny_spec(rig_dir))
    rng = np.random.default_rng(0)
    for k in (0, 1, 2):
        for triplet in sample_triplets(data, rng, 50, min_labeled=k):
            cams = [c for _, c in triplet]
            assert len(set(cams)) == 3 and len({f for f, _ in triplet}) == 1
            assert sum(bool(data.labeled[f, c]) for f, c in triplet) >= k
    with pytest.raises(ValueError, match="labeled_per_triplet"):
        sample_triplets(data, rng, 1, min_labeled=3 + 1)


def test_each_method_draws_its_own_branch_views(rig_dir):
    """cross: the triplets' views in order; prior: 3 x triplet_batch unlabeled views; no_aug:
    none. Only the methods with such a branch use the prior."""
    data, _ = load(tiny_spec(rig_dir))
    rng = np.random.default_rng(0)
    views, triplets = sample_branch_views("cross", data, rng, triplet_batch=4, labeled_per_triplet=1)
    assert len(triplets) == 4 and views == [v for t in triplets for v in t]
    assert all(sum(bool(data.labeled[f, c]) for f, c in t) >= 1 for t in triplets)

    views, triplets = sample_branch_views("prior", data, rng, triplet_batch=4, labeled_per_triplet=1)
    assert triplets is None and len(views) == 12
    assert not any(bool(data.labeled[f, c]) for f, c in views)
    assert sample_branch_views("no_aug", data, rng, triplet_batch=4, labeled_per_triplet=1) == ([], None)

    everything = load(tiny_spec(rig_dir, labeled_cameras=[f"cam{i:02d}" for i in range(6)]))[0]
    assert sample_branch_views("prior", everything, rng, triplet_batch=4, labeled_per_triplet=1) == ([], None)
    assert [uses_prior(m) for m in ("no_aug", "prior", "cross")] == [False, True, True]


def test_the_prior_term_counts_the_unlabeled_views_only(rig_dir):
    data, _ = load(tiny_spec(rig_dir))
    views = [(0, 0), (0, 1), (1, 3), (1, 2)]  # cam00 and cam02 labeled
    probs = torch.rand((4, data.size, data.size))
    priors = torch.rand((2, 6, data.size, data.size)) > 0.5
    expected = prior_loss(probs[[1, 2]], torch.stack([priors[0, 1], priors[1, 3]]).float())
    assert torch.equal(prior_term(probs, views, data.labeled, priors), expected)
    # A labeled view's own (random) prior never counts.
    assert not torch.equal(expected, prior_loss(probs, torch.stack([priors[f, c] for f, c in views]).float()))
    assert prior_term(probs[[0, 3]], [views[0], views[3]], data.labeled, priors) is None


def _triplet_probs(data, seed=0):
    """Random foreground beliefs for one triplet's views, as a leaf that collects gradients."""
    generator = torch.Generator().manual_seed(seed)
    return torch.rand((1, 3, data.size, data.size), generator=generator).requires_grad_(True)


def _loss(data, triplet, probs, choice, spec):
    return triplet_cross_loss(data, triplet, probs, choice, threshold=spec.prior_threshold, transfer=EXACT)


def test_a_held_soft_bound_lets_an_unlabeled_target_only_lower_beliefs(rig_dir):
    """unlabeled_bound "soft_raises_sources" (the paper): an unlabeled target raises its sources
    somewhere (a negative gradient); with "soft" a triplet of unlabeled views only pushes
    beliefs down."""
    spec = tiny_spec(rig_dir)
    data, _ = load(spec)
    triplet = [[(0, c) for c in (1, 3, 5)]]
    assert not any(bool(data.labeled[f, c]) for f, c in triplet[0])
    gradients = {}
    for bound in ("soft_raises_sources", "soft"):
        probs = _triplet_probs(data)
        loss, _ = _loss(data, triplet, probs, CrossSupervision(unlabeled_bound=bound), spec)
        loss.backward()
        gradients[bound] = probs.grad
    assert float(gradients["soft_raises_sources"].min()) < 0
    assert float(gradients["soft"].min()) >= 0
    assert float(gradients["soft"].max()) > 0


def test_labeled_views_can_enter_a_triplet_as_their_masks(rig_dir):
    """labeled_belief "mask": a labeled view's belief is its label, so its prediction takes no
    L_S gradient and the loss is the one computed with the masks in its place."""
    spec = tiny_spec(rig_dir)
    data, _ = load(spec)
    triplet = [[(0, 0), (0, 1), (0, 2)]]  # cam00 and cam02 labeled, cam01 not
    labeled = torch.tensor([bool(data.labeled[f, c]) for f, c in triplet[0]])
    assert labeled.tolist() == [True, False, True]

    probs = _triplet_probs(data)
    masks = CrossSupervision(labeled_per_triplet=0, labeled_belief="mask", unlabeled_bound="soft_raises_sources")
    loss, _ = _loss(data, triplet, probs, masks, spec)
    loss.backward()
    assert float(probs.grad[0, labeled].abs().max()) == 0.0
    assert float(probs.grad[0, ~labeled].abs().max()) > 0.0
    with torch.no_grad():
        substituted = probs.detach().clone()
        substituted[0, labeled] = data.label_masks[0, [0, 2]].float()
        expected = cross_view_loss(substituted, transfer_triplets(data, triplet, substituted, EXACT))
    assert torch.allclose(loss.detach(), expected)

    probs = _triplet_probs(data)
    loss, _ = _loss(data, triplet, probs, PAPER, spec)  # the paper's reading: predictions
    loss.backward()
    assert float(probs.grad[0, labeled].abs().max()) > 0.0


def test_binary_unlabeled_bound_is_the_hull_of_the_thresholded_sources(rig_dir):
    """unlabeled_bound "binary": an unlabeled target is bounded by the binary hull of its
    sources thresholded at prior_threshold (Eq. sfs, as the prior is), a constant; a labeled
    target keeps the soft, differentiable bound that raises its sources."""
    spec = tiny_spec(rig_dir)
    data, _ = load(spec)
    triplet = [[(0, 0), (0, 1), (0, 3)]]  # cam00 labeled, cam01 and cam03 not
    labeled = torch.tensor([bool(data.labeled[f, c]) for f, c in triplet[0]])
    assert labeled.tolist() == [True, False, False]

    probs = _triplet_probs(data)
    binary = CrossSupervision(unlabeled_bound="binary")
    beliefs, upper, _ = triplet_bounds(data, triplet, probs, binary, threshold=spec.prior_threshold, transfer=EXACT,
                                       only_read=False)  # every pixel of the labeled target, to compare
    with torch.no_grad():
        soft = transfer_triplets(data, triplet, beliefs, EXACT)
        hull = transfer_triplets(data, triplet, (beliefs > spec.prior_threshold).float(), EXACT)
    assert set(upper[0, ~labeled].unique().tolist()) == {0.0, 1.0}
    assert torch.equal(upper[0, ~labeled], hull[0, ~labeled])
    assert not torch.equal(hull[0, ~labeled], soft[0, ~labeled])  # the random beliefs are soft
    assert torch.equal(upper[0, labeled].detach(), soft[0, labeled])
    upper[0, ~labeled].sum().backward(retain_graph=True)
    assert probs.grad is None or float(probs.grad.abs().max()) == 0.0
    upper[0, labeled].sum().backward()
    assert float(probs.grad[0, ~labeled].abs().max()) > 0.0


def test_the_transfer_settings_reach_the_bounds(rig_dir):
    """Transfer.of(spec) carries tolerance_px into L_S: slack widens every bound."""
    spec = tiny_spec(rig_dir, tolerance_px=2.0)
    data, _ = load(spec)
    triplet = [[(0, 0), (0, 1), (0, 3)]]
    probs = _triplet_probs(data).detach()
    assert Transfer.of(spec) == Transfer(method="direct", tolerance_px=2.0)
    exact = transfer_triplets(data, triplet, probs, EXACT)
    wide = transfer_triplets(data, triplet, probs, Transfer.of(spec))
    assert bool((wide >= exact - 1e-6).all()) and float((wide - exact).max()) > 0.01


@pytest.mark.parametrize("choice", [TUNED, CrossSupervision(unlabeled_bound="soft"),
                                    CrossSupervision(unlabeled_bound="binary"), PAPER],
                         ids=["tuned", "soft", "binary", "paper"])
def test_searching_only_the_pixels_l_s_reads_changes_nothing(rig_dir, choice):
    """A labeled target whose belief is its mask is searched only inside the mask (read_pixels):
    L_S and its gradients are bitwise those of the full transfer, on triplets with 0, 1 and 2
    labeled views; the bound is the full one inside the mask and 1 outside."""
    spec = tiny_spec(rig_dir)
    data, _ = load(spec)
    triplets = [[(0, 0), (0, 1), (0, 2)], [(0, 0), (0, 1), (0, 3)], [(0, 1), (0, 3), (0, 5)]]
    results = {}
    for only_read in (False, True):
        probs = _triplet_probs(data, seed=3).expand(3, 3, data.size, data.size).clone().detach().requires_grad_()
        beliefs, upper, _ = triplet_bounds(data, triplets, probs, choice, threshold=spec.prior_threshold,
                                           transfer=EXACT, only_read=only_read)
        loss, _ = triplet_cross_loss(data, triplets, probs, choice, threshold=spec.prior_threshold, transfer=EXACT,
                                     only_read=only_read)
        (grad,) = torch.autograd.grad(loss, probs)
        results[only_read] = (beliefs.detach(), upper.detach(), loss.detach(), grad)
    (b_all, u_all, loss_all, grad_all), (b_read, u_read, loss_read, grad_read) = results[False], results[True]
    assert torch.equal(loss_read, loss_all) and torch.equal(grad_read, grad_all)
    assert float(grad_all.abs().max()) > 0
    labeled = torch.tensor([[bool(data.labeled[f, c]) for f, c in t] for t in triplets])
    assert labeled.sum(1).tolist() == [2, 1, 0]
    searched = (b_all > 0) | ~labeled[..., None, None] if choice.labeled_belief == "mask" else torch.ones_like(b_all) > 0
    assert torch.equal(u_read[searched], u_all[searched])
    assert bool((u_read[~searched] == 1).all())
    if choice.labeled_belief == "mask":
        assert bool((~searched).any())  # some rays were really skipped


def test_a_run_trains_bit_for_bit_the_same_searching_only_what_l_s_reads(rig_dir, monkeypatch):
    """The loop with read_pixels (the default) against the loop searching every pixel: the same
    losses and evaluations at every step, on the tiny deeplab (batch norm and all)."""
    import functools

    from crossview.train import loop
    from tests.crossview.train.runs import run

    spec = tiny_spec(rig_dir, triplet_batch=3, iterations=6, eval_interval=3)
    data, eval_set = load(spec)
    searched: list[int] = []

    def counting(jobs, roi, **kwargs):
        wanted = kwargs.get("wanted")
        searched.append(sum(int(w.sum()) if w is not None else j[0].height * j[0].width
                            for w, j in zip(wanted or [None] * len(jobs), jobs)))
        return shape_transfer_many(jobs, roi, **kwargs)

    monkeypatch.setattr("crossview.train.method.shape_transfer_many", counting)
    selected = run(spec, data, eval_set)
    read_counts, searched[:] = list(searched), []
    monkeypatch.setattr(loop, "triplet_cross_loss", functools.partial(triplet_cross_loss, only_read=False))
    every = run(spec, data, eval_set)
    assert selected.losses == every.losses and selected.evaluations == every.evaluations
    assert all("loss/cross" in row for row in every.losses)
    assert sum(read_counts) < sum(searched)  # rays were skipped, and it made no difference
