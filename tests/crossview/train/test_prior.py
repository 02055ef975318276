"""The prior z_hat: binary hulls of labeled masks, bootstrapped from a no_aug model's predictions
where a frame has fewer than two labeled views, widened by tolerance and margin."""
from __future__ import annotations

import torch

from crossview.train.data import EvalSet
from crossview.train.loop import train
from crossview.train.method import Transfer
from crossview.train.prior import (bootstrap_spec, compute_priors, frames_to_bootstrap, hull_priors,
                                   thresholded_predictions)
from tests.crossview.train.runs import load, run, tiny_spec


def test_frames_with_fewer_than_two_labeled_views_bootstrap_the_prior(rig_dir):
    """One labeled camera: every frame's prior comes from a no_aug model's thresholded predictions."""
    spec = tiny_spec(rig_dir, labeled_cameras=["cam00"], method="prior", iterations=6, bootstrap_iterations=3)
    data, eval_set = load(spec)
    assert frames_to_bootstrap(data.labeled) == [0, 1]
    calls = []

    def bootstrap():
        calls.append(1)
        return train(spec.model_copy(update={"method": "no_aug", "iterations": 3}), data, eval_set).model

    priors = compute_priors(data, spec, "cpu", bootstrap)
    assert calls == [1]
    unlabeled = ~data.labeled
    assert priors.shape == data.label_masks.shape
    # The hull of the other views' binarised predictions carves something: not the all-ones
    # "no evidence" prior, and it is computed for every unlabeled view.
    assert not bool(priors[unlabeled].all())
    # Without a bootstrap model those frames have no evidence: no constraint at all.
    assert bool(compute_priors(data, spec, "cpu", None).all())
    result = run(spec, data, eval_set)
    assert any("loss/prior" in row for row in result.losses)


def test_the_bootstrapped_hull_uses_masks_where_there_are_labels(rig_dir):
    """A labeled source enters the bootstrapped hull as its mask, never as the model's
    prediction: a wrong prediction of the labeled view changes nothing, one of an unlabeled
    source does."""
    spec = tiny_spec(rig_dir, labeled_cameras=["cam00"], method="prior")
    data, eval_set = load(spec)
    boot = train(bootstrap_spec(spec), data, EvalSet.empty(data.size)).model
    predicted = thresholded_predictions(boot, data, [0, 1], "cpu", spec.prior_threshold)
    assert set(predicted) == {(f, c) for f in (0, 1) for c in range(6)}
    assert all(p.shape == (data.size, data.size) and p.dtype == torch.bool for p in predicted.values())

    # Predictions that are right on every unlabeled view (their held-out masks) ...
    right = {view: mask for view, mask in zip(eval_set.views, eval_set.crop_masks)}
    right.update({(f, 0): ~data.label_masks[f, 0] for f in (0, 1)})  # ... and wrong on the labeled one
    settings = dict(threshold=spec.prior_threshold, transfer=Transfer.of(spec))
    hull = hull_priors(data, right, **settings)
    with_mask = hull_priors(data, {**right, **{(f, 0): data.label_masks[f, 0] for f in (0, 1)}}, **settings)
    assert torch.equal(hull, with_mask)
    unlabeled = ~data.labeled
    assert not bool(hull[unlabeled].all()) and bool(hull[unlabeled].any())
    blind = hull_priors(data, {**right, (0, 1): torch.zeros_like(right[(0, 1)])}, **settings)
    assert not torch.equal(blind[0], hull[0]) and torch.equal(blind[1], hull[1])


def test_tolerance_px_widens_the_prior_as_it_widens_the_transfer(rig_dir):
    """tolerance_px is slack for calibration error: the prior's hull gets it too, so a prior
    built with it contains the exact prior and is larger somewhere."""
    spec = tiny_spec(rig_dir, method="prior")
    data, _ = load(spec)
    exact = compute_priors(data, spec, "cpu", None)
    wide = compute_priors(data, spec.model_copy(update={"tolerance_px": 2.0}), "cpu", None)
    unlabeled = ~data.labeled
    assert bool((wide | ~exact)[unlabeled].all())          # wide contains exact
    assert int(wide[unlabeled].sum()) > int(exact[unlabeled].sum())


def test_prior_margin_dilates_the_prior_in_the_view_by_a_disc(rig_dir):
    """prior_margin_px: z_hat grows by a disc of that radius in the view's own pixels, and only
    on unlabeled views (labeled views never take L_P)."""
    from crossview.geometry.transfer import dilate_maps

    spec = tiny_spec(rig_dir, method="prior", prior_robust="transfer")  # the exact hull, as hull_priors below
    data, _ = load(spec)
    exact = compute_priors(data, spec, "cpu", None)
    wide = compute_priors(data, spec.model_copy(update={"prior_margin_px": 2.0}), "cpu", None)
    unlabeled = ~data.labeled
    expected = dilate_maps(exact[unlabeled][None].float(), 2.0)[0] > 0.5
    assert torch.equal(wide[unlabeled], expected)
    assert int(wide[unlabeled].sum()) > int(exact[unlabeled].sum())
    assert torch.equal(wide[~unlabeled], exact[~unlabeled])
    assert torch.equal(hull_priors(data, None, threshold=0.5, transfer=Transfer(), margin_px=2.0), wide)
