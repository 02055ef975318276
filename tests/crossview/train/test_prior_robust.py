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
    # The default since the sweep of docs/regimes.md (P2); "transfer" (the prior of before) stays a choice.
    assert spec_for(rig_dir, ["cam00", "cam01"]).prior_robust == "auto"
    assert spec_for(rig_dir, ["cam00", "cam01"], prior_robust="transfer").prior_robust == "transfer"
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
    spec = spec_for(rig_dir, ["cam00", "cam05"], prior_robust="transfer")  # the exact hull
    data, _ = load_rig_data(spec.rig, spec.labeled_cameras, size=SIZE)
    exact = compute_priors(data, spec, "cpu", None)
    assert torch.equal(compute_priors(data, spec.model_copy(update={"prior_robust": "half"}), "cpu", None), exact)


def test_half_of_five_is_robust_two_and_covers_more_of_the_truth(rig_dir):
    labeled = ["cam00", "cam02", "cam04", "cam06", "cam08"]
    spec = spec_for(rig_dir, labeled, prior_robust="transfer")  # the exact hull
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


# --- "auto": the labeled masks choose k (docs/regimes.md, candidate P2) ----------------------------
@pytest.fixture(scope="module")
def exact_rig_dir(tmp_path_factory) -> Path:
    from crossview.synth import make_scene

    out = tmp_path_factory.mktemp("rig") / "exact"
    make_scene(rig="dome", cameras=10, frames=1, size=(80, 60), seed=5, calib_noise=0.0).write(out)
    return out


@pytest.fixture(scope="module")
def noisy_rig_dir(tmp_path_factory) -> Path:
    from crossview.synth import make_scene

    out = tmp_path_factory.mktemp("rig") / "noisy"
    # 2 degrees and 2 percent: at this test's 40 px crops two labeled masks fall outside the others'
    # exact hull (1 degree is absorbed by the check's one-pixel erosion at 40 px, not at 96).
    make_scene(rig="dome", cameras=10, frames=1, size=(80, 60), seed=5, calib_noise=2.0).write(out)
    return out


FIVE = ["cam00", "cam02", "cam04", "cam06", "cam08"]


def test_auto_is_accepted_and_other_words_are_not(rig_dir):
    assert spec_for(rig_dir, FIVE, prior_robust="auto").prior_robust == "auto"
    with pytest.raises(SpecError, match="'prior_robust'.*'auto'"):
        spec_for(rig_dir, FIVE, prior_robust="automatic")


def test_auto_on_an_exact_rig_is_the_exact_prior_bit_for_bit(exact_rig_dir):
    from crossview.train.prior import auto_prior_k
    from crossview.train.method import Transfer

    spec = spec_for(exact_rig_dir, FIVE, prior_robust="transfer")
    data, _ = load_rig_data(spec.rig, spec.labeled_cameras, size=SIZE)
    # Exact calibration and exact masks: every labeled mask lies inside the others' exact hull
    # (the transfer is an upper bound of the truth), so the masks ask for nothing left out.
    assert auto_prior_k(data, 0, Transfer.of(spec, data)) == 0
    exact = compute_priors(data, spec, "cpu", None)
    assert torch.equal(compute_priors(data, spec.model_copy(update={"prior_robust": "auto"}), "cpu", None), exact)


def test_auto_with_two_labeled_views_is_the_exact_prior(rig_dir):
    spec = spec_for(rig_dir, ["cam00", "cam05"], prior_robust="transfer")
    data, _ = load_rig_data(spec.rig, spec.labeled_cameras, size=SIZE)
    exact = compute_priors(data, spec, "cpu", None)
    assert torch.equal(compute_priors(data, spec.model_copy(update={"prior_robust": "auto"}), "cpu", None), exact)


def test_auto_on_a_miscalibrated_rig_leaves_out_what_the_labeled_masks_ask_and_covers_more(noisy_rig_dir):
    from crossview.check import check_rig
    from crossview.train.method import Transfer
    from crossview.train.method import check_inputs
    from crossview.train.prior import auto_prior_k

    spec = spec_for(noisy_rig_dir, FIVE, prior_robust="transfer")
    data, eval_set = load_rig_data(spec.rig, FIVE, size=SIZE)
    transfer = Transfer.of(spec, data)
    k = auto_prior_k(data, 0, transfer)
    assert 1 <= k <= 2  # at most half of the hull's sources, (5 - 1) // 2
    # k is the smallest count at which every labeled mask is covered by the others' hull.
    cameras, masks, in_image = check_inputs(data, 0)
    covered = [all(r.passed or r.cover != r.cover for r in check_rig(cameras, masks, data.roi.as_tuple(),
                                                                     method=transfer.method, robust=j,
                                                                     find_culprits=False, in_image=in_image))
               for j in range(k + 1)]
    assert covered[-1] and not any(covered[:-1]), covered
    exact = compute_priors(data, spec, "cpu", None)
    auto = compute_priors(data, spec.model_copy(update={"prior_robust": "auto"}), "cpu", None)
    assert torch.equal(auto, compute_priors(data, spec.model_copy(update={"prior_robust": k}), "cpu", None))
    unlabeled = ~data.labeled
    assert bool((auto | ~exact)[unlabeled].all())  # the chosen prior contains the exact one
    truth = eval_set.crop_masks
    views = [c for _, c in eval_set.views]
    assert int((truth & ~auto[0, views]).sum()) < int((truth & ~exact[0, views]).sum())
