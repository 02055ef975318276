"""The spec's ``transfer_robust`` (issue 11, point 4): off by default; when set, training's prior
hull and transfers leave out the k most carving sources, as ``crossview check --robust K`` does."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch

from crossview.train.data import load_rig_data
from crossview.train.method import Transfer
from crossview.train.spec import ExperimentSpec, SpecError

SIZE = 48


@pytest.fixture(scope="module")
def rig_dir(tmp_path_factory) -> Path:
    from crossview.synth import make_scene

    out = tmp_path_factory.mktemp("rig") / "dome"
    make_scene(rig="dome", cameras=6, frames=1, size=(96, 72), seed=3).write(out)
    return out


def spec_for(rig_dir, **changes) -> ExperimentSpec:
    # The prior on transfer_robust's rule (prior_robust "transfer", not the default "auto"): this
    # file is about what the transfer's rule does to the prior's hull.
    fields = dict(rig=str(rig_dir), labeled_cameras=["cam00", "cam01", "cam02", "cam04"], method="prior",
                  preset="tiny", input_size=SIZE, iterations=2, device="cpu", seed=1, prior_robust="transfer")
    fields.update(changes)
    return ExperimentSpec(**fields)


def test_transfer_robust_is_off_by_default_and_a_count(rig_dir):
    assert spec_for(rig_dir).transfer_robust == 0
    assert spec_for(rig_dir, transfer_robust=2).transfer_robust == 2
    with pytest.raises(SpecError, match="'transfer_robust'"):
        spec_for(rig_dir, transfer_robust=-1)


def test_robust_prior_tolerates_one_corrupted_labeled_mask(rig_dir):
    from crossview.train.loop import compute_priors

    spec = spec_for(rig_dir)
    data, eval_set = load_rig_data(spec.rig, spec.labeled_cameras, size=spec.input_size)
    # One labeled view's mask loses its subject's upper half.
    bad = data.camera_names.index("cam01")
    rows = torch.nonzero(data.label_masks[0, bad].any(1)).squeeze(1).double()
    data.label_masks[0, bad, : int(rows.mean())] = False
    exact = compute_priors(data, spec, "cpu", None)
    robust = compute_priors(data, spec.model_copy(update={"transfer_robust": 1}), "cpu", None)
    unlabeled = ~data.labeled
    assert bool((robust | ~exact)[unlabeled].all())  # robust contains exact
    truth = eval_set.crop_masks  # the unlabeled views' true masks, in the same crops
    views = [c for _, c in eval_set.views]
    miss_exact = int((truth & ~exact[0, views]).sum())
    miss_robust = int((truth & ~robust[0, views]).sum())
    assert miss_exact > 0.05 * int(truth.sum())  # the corrupted mask carves the others
    assert miss_robust <= 0.01 * int(truth.sum()), (miss_exact, miss_robust, int(truth.sum()))


# ------------------------------------------------------------------------------ per-view rule
def test_transfer_robust_takes_the_per_view_rule_by_name(rig_dir):
    assert spec_for(rig_dir, transfer_robust="views").transfer_robust == "views"
    with pytest.raises(SpecError, match="'transfer_robust'"):
        spec_for(rig_dir, transfer_robust="some")
    with pytest.raises(ValueError, match="pass it"):
        Transfer.of(spec_for(rig_dir, transfer_robust="views"))


def test_per_view_prior_leaves_out_the_corrupted_labeled_view_only(rig_dir):
    from crossview.train.loop import compute_priors

    spec = spec_for(rig_dir, transfer_robust="views")
    data, eval_set = load_rig_data(spec.rig, spec.labeled_cameras, size=spec.input_size)
    exact = compute_priors(data, spec.model_copy(update={"transfer_robust": 0}), "cpu", None)
    assert Transfer.of(spec, data).left_out == frozenset()  # exact labels: nothing flagged ...
    assert torch.equal(compute_priors(data, spec, "cpu", None), exact)  # ... and the exact prior
    bad = data.camera_names.index("cam01")
    rows = torch.nonzero(data.label_masks[0, bad].any(1)).squeeze(1).double()
    data.label_masks[0, bad, : int(rows.mean())] = False
    assert Transfer.of(spec, data).left_out == frozenset({bad})
    ruled = compute_priors(data, spec, "cpu", None)
    truth = eval_set.crop_masks
    views = [c for _, c in eval_set.views]
    assert int((truth & ~ruled[0, views]).sum()) <= 0.01 * int(truth.sum())


def test_evidence_sets_the_left_out_cameras_maps_to_one(rig_dir):
    spec = spec_for(rig_dir)
    data, _ = load_rig_data(spec.rig, spec.labeled_cameras, size=spec.input_size)
    maps = torch.rand(2, SIZE, SIZE, requires_grad=True)
    out = Transfer(left_out=frozenset({3})).evidence(data, [1, 3], maps)
    assert torch.equal(out[1], torch.ones(SIZE, SIZE))
    assert torch.equal(out[0], data.source_evidence([1], maps[:1])[0])
    out.sum().backward()
    assert float(maps.grad[1].abs().sum()) == 0.0
