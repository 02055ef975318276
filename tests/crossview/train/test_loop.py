"""The training loop end to end on a tiny synthetic rig: every method trains, evaluation masks
never reach a loss, cross-supervision does what it is for, resume repeats the run, and the
prior is a step of its own before the loop (prepare_priors)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from crossview.train import loop
from crossview.train.data import EvalSet
from crossview.train.loop import Callbacks, prepare_priors, train
from tests.crossview.train.runs import load, run, tiny_spec


@pytest.mark.parametrize("method", ["no_aug", "prior", "cross"])
def test_each_method_runs_and_lowers_its_loss(rig_dir, method):
    spec = tiny_spec(rig_dir, method=method, iterations=30, eval_interval=30, color_augment=False)
    data, eval_set = load(spec)
    result = run(spec, data, eval_set)
    totals = [row["loss/total"] for row in result.losses]
    assert len(totals) == 30
    assert np.mean(totals[-5:]) < np.mean(totals[:5])
    assert all(("loss/cross" in row) == (method == "cross") for row in result.losses)
    if method in ("prior", "cross"):
        assert any("loss/prior" in row for row in result.losses)
    else:
        assert not any("loss/prior" in row for row in result.losses)
    overall = result.metrics["overall"]
    assert 0.0 <= overall["iou"] <= 1.0 and 0.0 <= overall["pixel_acc"] <= 1.0
    assert overall["views"] == len(eval_set.views) > 0


def test_evaluation_masks_never_influence_training(rig_dir):
    spec = tiny_spec(rig_dir, method="cross")
    data, eval_set = load(spec)
    reference = run(spec, data, eval_set).losses

    blanked = type(eval_set)(eval_set.views, torch.zeros_like(eval_set.crop_masks),
                             [np.zeros_like(m) for m in eval_set.full_masks])
    shuffled = type(eval_set)(eval_set.views, eval_set.crop_masks[torch.randperm(len(eval_set.views))],
                              eval_set.full_masks[::-1])
    for other in (blanked, shuffled):
        losses = run(spec, data, other).losses
        assert losses == reference  # bit-identical floats, every term, every iteration


def test_cross_supervision_pulls_an_unlabeled_view_into_the_hull(rig_dir):
    """Three views of one frame, one unlabeled: its L_S falls as training goes on."""
    spec = tiny_spec(rig_dir, labeled_cameras=["cam00", "cam02"], frames=[0], method="cross",
                     lambda_s=20.0, lambda_p=0.0, iterations=40, eval_interval=40, color_augment=False)
    data, eval_set = load(spec)
    # Keep three cameras only: two labeled, one unlabeled (cam04), so every triplet is this one.
    keep = [data.camera_names.index(n) for n in ("cam00", "cam02", "cam04")]
    data.images = data.images[:, keep]
    data.label_masks = data.label_masks[:, keep]
    data.labeled = data.labeled[:, keep]
    data.cameras = [data.cameras[i] for i in keep]
    data.full_cameras = [data.full_cameras[i] for i in keep]
    data.boxes = [data.boxes[i] for i in keep]
    data.camera_names = ["cam00", "cam02", "cam04"]
    eval_set.views = []

    from crossview.geometry import shape_transfer
    from crossview.losses import cross_view_loss

    def unlabeled_violation(model):
        model.eval()
        with torch.no_grad():
            probs = torch.softmax(model(data.images[0].float() / 255), dim=1)[:, 1]
        hull = shape_transfer(data.cameras[2], data.cameras[:2], probs[:2], data.roi.as_tuple())
        model.train()
        return float(cross_view_loss(probs[2], hull))

    torch.manual_seed(spec.seed)
    from crossview.model import build_model

    before = unlabeled_violation(build_model(spec.model, preset=spec.preset))
    result = run(spec, data, eval_set)
    after = unlabeled_violation(result.model)
    baseline = unlabeled_violation(run(spec.model_copy(update={"method": "no_aug"}), data, eval_set).model)
    assert after < before and after < baseline
    cross = [row["loss/cross"] for row in result.losses]
    assert np.mean(cross[-5:]) < np.mean(cross[:5])


def test_resume_reproduces_the_next_losses(rig_dir, tmp_path):
    from crossview.train.checkpoint import load_checkpoint, save_checkpoint

    spec = tiny_spec(rig_dir, method="cross", iterations=10, checkpoint_interval=5)
    data, eval_set = load(spec)
    saved = {}

    def on_checkpoint(iteration, state):
        if iteration == 5:
            save_checkpoint(tmp_path / "ckpt.pt", **state)
            saved["done"] = True

    full = run(spec, data, eval_set, Callbacks(on_checkpoint=on_checkpoint)).losses
    assert saved
    resumed = run(spec, data, eval_set, resume=load_checkpoint(tmp_path / "ckpt.pt")).losses
    assert [r["iteration"] for r in resumed] == list(range(6, 11))
    assert resumed == full[5:]


def test_prior_and_cross_runs_need_their_priors(rig_dir):
    """The prior is prepared before the loop, never inside it: without it, train says how to
    get it; no_aug has none."""
    data, eval_set = load(tiny_spec(rig_dir))
    for method in ("prior", "cross"):
        with pytest.raises(ValueError, match="prepare_priors"):
            train(tiny_spec(rig_dir, method=method), data, eval_set)
    assert prepare_priors(tiny_spec(rig_dir, method="no_aug"), data) is None
    assert len(train(tiny_spec(rig_dir, method="no_aug", iterations=2), data, eval_set).losses) == 2


@pytest.fixture
def train_calls(monkeypatch):
    """Every call prepare_priors makes to train (the bootstrap model), recorded."""
    calls = []

    def recording_train(spec, data, eval_set, *args, **kwargs):
        calls.append((spec, eval_set))
        return train(spec, data, eval_set, *args, **kwargs)

    monkeypatch.setattr(loop, "train", recording_train)
    return calls


def test_the_bootstrap_is_one_no_aug_run_only_where_a_frame_needs_it(rig_dir, train_calls):
    """Paper, Bootstrapping Prior: with fewer than two labeled views in a frame, a no_aug model
    of bootstrap_iterations is trained first, with nothing to evaluate; with two or more in
    every frame, no model is trained at all."""
    spec = tiny_spec(rig_dir, method="prior")  # three labeled cameras in every frame
    data, _ = load(spec)
    assert not bool(prepare_priors(spec, data)[~data.labeled].all())  # the masks' hull carves
    assert train_calls == []

    spec = tiny_spec(rig_dir, method="cross", labeled_cameras=["cam00"], iterations=12, bootstrap_iterations=5)
    data, _ = load(spec)
    priors = prepare_priors(spec, data)
    assert len(train_calls) == 1
    boot_spec, boot_eval = train_calls[0]
    assert boot_spec.method == "no_aug" and boot_spec.iterations == 5 and boot_eval.views == []
    assert {k: v for k, v in boot_spec.model_dump().items() if k not in ("method", "iterations", "eval_interval",
                                                                          "log_interval", "checkpoint_interval")} \
        == {k: v for k, v in spec.model_dump().items() if k not in ("method", "iterations", "eval_interval",
                                                                     "log_interval", "checkpoint_interval")}
    assert not bool(priors[~data.labeled].all())  # the bootstrap model's hull carves something


def test_a_resumed_run_keeps_the_priors_of_its_checkpoint(rig_dir, tmp_path, train_calls):
    from crossview.train.checkpoint import load_checkpoint, save_checkpoint

    spec = tiny_spec(rig_dir, method="prior", labeled_cameras=["cam00"], iterations=4, checkpoint_interval=4)
    data, eval_set = load(spec)
    priors = prepare_priors(spec, data)
    assert len(train_calls) == 1
    train(spec, data, eval_set, Callbacks(on_checkpoint=lambda i, state: save_checkpoint(tmp_path / "c.pt", **state)),
          priors=priors)
    ckpt = load_checkpoint(tmp_path / "c.pt")
    assert torch.equal(prepare_priors(spec, data, resume=ckpt), priors)
    assert len(train_calls) == 1  # resuming trains no second bootstrap model


def test_an_empty_evaluation_set_evaluates_nothing(rig_dir):
    spec = tiny_spec(rig_dir, method="no_aug", iterations=3, eval_interval=1)
    data, _ = load(spec)
    result = train(spec, data, EvalSet.empty(data.size))
    assert result.evaluations == [] and result.metrics == {} and len(result.losses) == 3
