"""The prior's own robust rule (issue 25 item 2, spec ``prior_robust``): "transfer" is today's
prior (the transfer's ``transfer_robust``), an int k leaves out the k most carving labeled masks at
each point, "half" leaves out (n - 1) // 2 of a hull's n sources: exact with 2 labeled views,
tolerant of miscalibration where many labeled masks each carve a little."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch

from crossview.train.data import load_rig_data
from crossview.train.prior import compute_priors, prior_robust_k
from crossview.train.spec import ExperimentSpec, SpecError

SIZE = 40


@pytest.fixture(scope="module")
def rig_dir(tmp_path_factory) -> Path:
    from crossview.synth import make_scene

    out = tmp_path_factory.mktemp("rig") / "handheld"
    # Miscalibrated cameras (1 degree, 1 percent): the exact hull of many masks over-carves.
    make_scene(rig="dome", cameras=10, frames=1, size=(80, 60), seed=5, calib_noise=1.0).write(out)
    return out


def spec_for(rig_dir, labeled, **changes) -> ExperimentSpec:
    fields = dict(rig=str(rig_dir), labeled_cameras=labeled, method="prior", preset="tiny",
                  input_size=SIZE, iterations=2, device="cpu", seed=1)
    fields.update(changes)
    return ExperimentSpec(**fields)


def test_the_rule_and_its_validation(rig_dir):
    assert spec_for(rig_dir, ["cam00", "cam01"]).prior_robust == "transfer"  # today's prior by default
    assert [prior_robust_k("half", 0, n) for n in (1, 2, 3, 4, 5, 8)] == [0, 0, 1, 1, 2, 3]
    assert prior_robust_k("transfer", 2, 5) == 2 and prior_robust_k("transfer", "views", 5) == 0
    assert prior_robust_k(1, 0, 5) == 1
    for bad in (-1, "most", True, 1.5, 10**6):
        with pytest.raises(SpecError, match="'prior_robust'"):
            spec_for(rig_dir, ["cam00", "cam01"], prior_robust=bad)


def test_transfer_robust_is_bounded_where_it_is_parsed(rig_dir):
    # A number of sources to leave out at each point: far past any rig's cameras is a typo, and an
    # unbounded int reaches torch.topk's k (hostile input is normal input: bounded where parsed).
    assert spec_for(rig_dir, ["cam00", "cam01"], transfer_robust=1000).transfer_robust == 1000
    assert spec_for(rig_dir, ["cam00", "cam01"], transfer_robust="views").transfer_robust == "views"
    for bad in (-1, 1001, 10**18, True, 1.5, "half"):
        with pytest.raises(SpecError, match="'transfer_robust'"):
            spec_for(rig_dir, ["cam00", "cam01"], transfer_robust=bad)


def test_half_is_exact_with_two_labeled_views(rig_dir):
    spec = spec_for(rig_dir, ["cam00", "cam05"])
    data, _ = load_rig_data(spec.rig, spec.labeled_cameras, size=SIZE)
    exact = compute_priors(data, spec, "cpu", None)
    assert torch.equal(compute_priors(data, spec.model_copy(update={"prior_robust": "half"}), "cpu", None), exact)


def test_half_of_five_is_robust_two_and_covers_more_of_the_truth(rig_dir):
    labeled = ["cam00", "cam02", "cam04", "cam06", "cam08"]
    spec = spec_for(rig_dir, labeled)
    data, eval_set = load_rig_data(spec.rig, labeled, size=SIZE)
    exact = compute_priors(data, spec, "cpu", None)
    half = compute_priors(data, spec.model_copy(update={"prior_robust": "half"}), "cpu", None)
    two = compute_priors(data, spec.model_copy(update={"prior_robust": 2}), "cpu", None)
    assert torch.equal(half, two)
    unlabeled = ~data.labeled
    assert bool((half | ~exact)[unlabeled].all())  # the tolerant prior contains the exact one
    truth = eval_set.crop_masks
    views = [c for _, c in eval_set.views]
    miss_exact = int((truth & ~exact[0, views]).sum())
    miss_half = int((truth & ~half[0, views]).sum())
    assert miss_exact > 0  # miscalibration: the exact hull of five masks cuts the subject
    assert miss_half < miss_exact, (miss_half, miss_exact)
    # The transfer of L_S is not changed by the prior's rule.
    assert spec.model_copy(update={"prior_robust": "half"}).transfer_robust == 0
