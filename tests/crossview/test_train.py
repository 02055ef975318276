"""The training loop end to end on a tiny synthetic rig: methods, isolation of evaluation masks,
resume, recordings, prediction export and the command line."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from crossview.train.data import load_rig_data
from crossview.train.loop import Callbacks, train
from crossview.train.spec import ExperimentSpec, SpecError

SIZE = 48


@pytest.fixture(scope="module")
def rig_dir(tmp_path_factory) -> Path:
    from crossview.synth import make_scene

    out = tmp_path_factory.mktemp("rig") / "dome"
    make_scene(rig="dome", cameras=6, frames=2, size=(96, 72), seed=3).write(out)
    return out


def tiny_spec(rig_dir, **changes) -> ExperimentSpec:
    fields = dict(rig=str(rig_dir), labeled_cameras=["cam00", "cam02", "cam04"], method="cross",
                  preset="tiny", input_size=SIZE, iterations=12, lr=3e-3, warmup_iterations=2,
                  supervised_batch=3, triplet_batch=1, eval_interval=6, log_interval=6, checkpoint_interval=6,
                  record_views=2, bootstrap_iterations=4, device="cpu", seed=1)
    fields.update(changes)
    return ExperimentSpec(**fields)


def load(spec):
    return load_rig_data(spec.rig, spec.labeled_cameras, size=spec.input_size, crop_margin=spec.crop_margin)


@pytest.mark.parametrize("method", ["no_aug", "prior", "cross"])
def test_each_method_runs_and_lowers_its_loss(rig_dir, method):
    spec = tiny_spec(rig_dir, method=method, iterations=30, eval_interval=30, color_augment=False)
    data, eval_set = load(spec)
    result = train(spec, data, eval_set)
    totals = [row["loss/total"] for row in result.losses]
    assert len(totals) == 30
    assert np.mean(totals[-5:]) < np.mean(totals[:5])
    if method == "cross":
        assert all("loss/cross" in row for row in result.losses)
    if method in ("prior", "cross"):
        assert any("loss/prior" in row for row in result.losses)
    overall = result.metrics["overall"]
    assert 0.0 <= overall["iou"] <= 1.0 and 0.0 <= overall["pixel_acc"] <= 1.0
    assert overall["views"] == len(eval_set.views) > 0


def test_evaluation_masks_never_influence_training(rig_dir):
    spec = tiny_spec(rig_dir, method="cross")
    data, eval_set = load(spec)
    reference = train(spec, data, eval_set).losses

    blanked = type(eval_set)(eval_set.views, torch.zeros_like(eval_set.crop_masks),
                             [np.zeros_like(m) for m in eval_set.full_masks])
    shuffled = type(eval_set)(eval_set.views, eval_set.crop_masks[torch.randperm(len(eval_set.views))],
                              eval_set.full_masks[::-1])
    for other in (blanked, shuffled):
        losses = train(spec, data, other).losses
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
    result = train(spec, data, eval_set)
    after = unlabeled_violation(result.model)
    baseline = unlabeled_violation(train(spec.model_copy(update={"method": "no_aug"}), data, eval_set).model)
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

    full = train(spec, data, eval_set, Callbacks(on_checkpoint=on_checkpoint)).losses
    assert saved
    resumed = train(spec, data, eval_set, resume=load_checkpoint(tmp_path / "ckpt.pt")).losses
    assert [r["iteration"] for r in resumed] == list(range(6, 11))
    assert resumed == full[5:]


def test_offline_run_writes_a_readable_recording_and_exports_masks(rig_dir, tmp_path):
    import rerun as rr

    from crossview.predict import predict_rig, rle_decode
    from crossview.train.checkpoint import load_checkpoint
    from crossview.train.offline import run_offline

    spec = tiny_spec(rig_dir, method="cross")
    result = run_offline(spec, tmp_path / "run", progress=False, run_id="run-test")
    summary = json.loads((tmp_path / "run" / "result.json").read_text())
    assert summary["iterations"] == spec.iterations and summary["run_id"] == "run-test"
    assert summary["metrics"]["iou"] == pytest.approx(result.metrics["overall"]["iou"])

    paths = {chunk.entity_path.strip("/") for chunk in rr.chunk.RrdReader(str(tmp_path / "run" / "run.rrd")).stream()}
    for cam in ("cam00", "cam01"):
        assert f"rig/{cam}" in paths
    assert "roi" in paths
    for kind in ("image", "prediction", "upper_bound", "prior"):
        assert any(p.endswith("/" + kind) for p in paths), kind
    assert any(p.endswith("/ground_truth") for p in paths)
    assert {"loss/total", "loss/cross", "metric/iou"} <= paths

    export = predict_rig(load_checkpoint(tmp_path / "run" / "checkpoint.pt"), rig_dir, tmp_path / "export",
                         progress=False)
    coco = json.loads((export / "predictions.json").read_text())
    assert len(coco["images"]) == 6 * 2 == len(coco["annotations"])
    first = coco["annotations"][0]
    image = coco["images"][0]
    import cv2

    png = cv2.imread(str(export / "masks" / image["file_name"]), cv2.IMREAD_GRAYSCALE) > 0
    assert png.shape == (72, 96)
    assert (rle_decode(first["segmentation"]) == png).all() and first["area"] == int(png.sum())


def test_command_line_train_and_compare(rig_dir, tmp_path, capsys):
    from crossview.cli import main
    from crossview.train.spec import save_spec

    spec_path = tmp_path / "spec.yaml"
    save_spec(tiny_spec(rig_dir, method="no_aug", iterations=4), spec_path)
    assert main(["train", str(spec_path), "--out", str(tmp_path / "one"), "--quiet", "--iterations", "3"]) == 0
    assert json.loads((tmp_path / "one" / "result.json").read_text())["iterations"] == 3

    assert main(["train", str(spec_path), "--out", str(tmp_path / "bad"), "--size", "8"]) == 2
    assert "input_size" in capsys.readouterr().err

    rc = main(["compare", "--rig", str(rig_dir), "--methods", "no_aug,cross", "--labeled", "1,2",
               "--label-pool", "all", "--spec", str(spec_path), "--out", str(tmp_path / "grid"),
               "--quiet", "--iterations", "3"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "No aug" in out and "Cross" in out and "IoU@1" in out and "Acc@2" in out
    rows = json.loads((tmp_path / "grid" / "results.json").read_text())["runs"]
    assert {(r["method"], r["labeled"]) for r in rows} == {("no_aug", 1), ("no_aug", 2), ("cross", 1), ("cross", 2)}
    one = next(r for r in rows if r["labeled"] == 1)["labeled_cameras"]
    two = next(r for r in rows if r["labeled"] == 2)["labeled_cameras"]
    assert set(one) < set(two)  # nested draws: a controlled comparison
    assert (tmp_path / "grid" / "results.png").stat().st_size > 0
    assert (tmp_path / "grid" / "cross-L2" / "run.rrd").exists()
    assert (tmp_path / "grid" / "cross-L2" / "checkpoint.pt").exists()

    assert main(["compare", "--rig", str(rig_dir), "--methods", "bogus", "--out", str(tmp_path / "x")]) == 2
    assert "--methods" in capsys.readouterr().err


def test_triplets_can_be_required_to_contain_labeled_views(rig_dir):
    from crossview.train.loop import sample_triplets

    data, _ = load(tiny_spec(rig_dir))
    rng = np.random.default_rng(0)
    for k in (0, 1, 2):
        for triplet in sample_triplets(data, rng, 50, min_labeled=k):
            cams = [c for _, c in triplet]
            assert len(set(cams)) == 3 and len({f for f, _ in triplet}) == 1
            assert sum(bool(data.labeled[f, c]) for f, c in triplet) >= k
    with pytest.raises(ValueError, match="triplet_min_labeled"):
        sample_triplets(data, rng, 1, min_labeled=3 + 1)


def test_frames_with_fewer_than_two_labeled_views_bootstrap_the_prior(rig_dir):
    """One labeled camera: every frame's prior comes from a no_aug model's thresholded predictions."""
    from crossview.train.loop import compute_priors

    spec = tiny_spec(rig_dir, labeled_cameras=["cam00"], method="prior", iterations=6, bootstrap_iterations=3)
    data, eval_set = load(spec)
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
    result = train(spec, data, eval_set)
    assert any("loss/prior" in row for row in result.losses)


def test_tolerance_px_widens_the_prior_as_it_widens_the_transfer(rig_dir):
    """tolerance_px is slack for calibration error: the prior's hull gets it too, so a prior
    built with it contains the exact prior and is larger somewhere."""
    from crossview.train.loop import compute_priors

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
    from crossview.train.loop import compute_priors

    spec = tiny_spec(rig_dir, method="prior")
    data, _ = load(spec)
    exact = compute_priors(data, spec, "cpu", None)
    wide = compute_priors(data, spec.model_copy(update={"prior_margin_px": 2.0}), "cpu", None)
    unlabeled = ~data.labeled
    expected = dilate_maps(exact[unlabeled][None].float(), 2.0)[0] > 0.5
    assert torch.equal(wide[unlabeled], expected)
    assert int(wide[unlabeled].sum()) > int(exact[unlabeled].sum())
    assert torch.equal(wide[~unlabeled], exact[~unlabeled])


def _triplet_probs(data, triplet, seed=0):
    """Random foreground beliefs for one triplet's views, as a leaf that collects gradients."""
    generator = torch.Generator().manual_seed(seed)
    return torch.rand((1, 3, data.size, data.size), generator=generator).requires_grad_(True)


def test_source_push_labeled_lets_an_unlabeled_target_only_lower_beliefs(rig_dir):
    """With source_push "all" (the paper) an unlabeled target raises its sources somewhere (a
    negative gradient); with "labeled" a triplet of unlabeled views only pushes beliefs down."""
    from crossview.train.loop import triplet_cross_loss

    spec = tiny_spec(rig_dir)
    data, _ = load(spec)
    triplet = [[(0, c) for c in (1, 3, 5)]]
    assert not any(bool(data.labeled[f, c]) for f, c in triplet[0])
    gradients = {}
    for push in ("all", "labeled"):
        probs = _triplet_probs(data, triplet)
        loss, _ = triplet_cross_loss(data, spec.model_copy(update={"source_push": push}), triplet, probs)
        loss.backward()
        gradients[push] = probs.grad
    assert float(gradients["all"].min()) < 0
    assert float(gradients["labeled"].min()) >= 0
    assert float(gradients["labeled"].max()) > 0


def test_labeled_views_can_enter_a_triplet_as_their_masks(rig_dir):
    """triplet_labeled_belief "mask": a labeled view's belief is its label, so its prediction
    takes no L_S gradient and the loss is the one computed with the masks in its place."""
    from crossview.losses import cross_view_loss
    from crossview.train.loop import transfer_triplets, triplet_cross_loss

    spec = tiny_spec(rig_dir, triplet_labeled_belief="prediction", source_push="all")  # the paper's reading
    data, _ = load(spec)
    triplet = [[(0, 0), (0, 1), (0, 2)]]  # cam00 and cam02 labeled, cam01 not
    labeled = torch.tensor([bool(data.labeled[f, c]) for f, c in triplet[0]])
    assert labeled.tolist() == [True, False, True]

    probs = _triplet_probs(data, triplet)
    loss, _ = triplet_cross_loss(data, spec.model_copy(update={"triplet_labeled_belief": "mask"}), triplet, probs)
    loss.backward()
    assert float(probs.grad[0, labeled].abs().max()) == 0.0
    assert float(probs.grad[0, ~labeled].abs().max()) > 0.0
    with torch.no_grad():
        substituted = probs.detach().clone()
        substituted[0, labeled] = data.label_masks[0, [0, 2]].float()
        expected = cross_view_loss(substituted, transfer_triplets(data, spec, triplet, substituted))
    assert torch.allclose(loss.detach(), expected)

    probs = _triplet_probs(data, triplet)
    loss, _ = triplet_cross_loss(data, spec, triplet, probs)
    loss.backward()
    assert float(probs.grad[0, labeled].abs().max()) > 0.0


def test_binary_unlabeled_bound_is_the_hull_of_the_thresholded_sources(rig_dir):
    """unlabeled_bound "binary": an unlabeled target is bounded by the binary hull of its
    sources thresholded at prior_threshold (Eq. sfs, as the prior is), a constant; a labeled
    target keeps the soft, differentiable bound that raises its sources."""
    from crossview.train.loop import transfer_triplets, triplet_bounds

    spec = tiny_spec(rig_dir, unlabeled_bound="binary")
    data, _ = load(spec)
    triplet = [[(0, 0), (0, 1), (0, 3)]]  # cam00 labeled, cam01 and cam03 not
    labeled = torch.tensor([bool(data.labeled[f, c]) for f, c in triplet[0]])
    assert labeled.tolist() == [True, False, False]

    probs = _triplet_probs(data, triplet)
    beliefs, upper, _ = triplet_bounds(data, spec, triplet, probs)
    with torch.no_grad():
        soft = transfer_triplets(data, spec, triplet, beliefs)
        hull = transfer_triplets(data, spec, triplet, (beliefs > spec.prior_threshold).float())
    assert set(upper[0, ~labeled].unique().tolist()) == {0.0, 1.0}
    assert torch.equal(upper[0, ~labeled], hull[0, ~labeled])
    assert not torch.equal(hull[0, ~labeled], soft[0, ~labeled])  # the random beliefs are soft
    assert torch.equal(upper[0, labeled].detach(), soft[0, labeled])
    upper[0, ~labeled].sum().backward(retain_graph=True)
    assert probs.grad is None or float(probs.grad.abs().max()) == 0.0
    upper[0, labeled].sum().backward()
    assert float(probs.grad[0, ~labeled].abs().max()) > 0.0


def test_labeled_sources_weighting_halves_a_bound_through_one_prediction(rig_dir):
    """unlabeled_target_weight "labeled_sources": an unlabeled target's L_S term counts by the
    share of its two sources that are labeled (masks); labeled targets count fully."""
    from crossview.losses import cross_view_loss
    from crossview.train.loop import triplet_bounds, triplet_cross_loss

    spec = tiny_spec(rig_dir, unlabeled_target_weight="labeled_sources")
    data, _ = load(spec)
    triplet = [[(0, 0), (0, 1), (0, 2)]]  # cam00 and cam02 labeled, cam01 not
    probs = _triplet_probs(data, triplet)
    loss, _ = triplet_cross_loss(data, spec, triplet, probs)
    with torch.no_grad():
        beliefs, upper, _ = triplet_bounds(data, spec, triplet, probs)
        per_view = cross_view_loss(beliefs, upper, reduction="none").mean(dim=(-2, -1))[0]
    # Labeled targets count fully, and cam01's two sources are both masks: every weight is 1.
    assert torch.allclose(loss.detach(), per_view.mean())

    triplet = [[(0, 0), (0, 1), (0, 3)]]  # cam00 labeled, cam01 and cam03 not
    probs = _triplet_probs(data, triplet)
    loss, _ = triplet_cross_loss(data, spec, triplet, probs)
    with torch.no_grad():
        beliefs, upper, _ = triplet_bounds(data, spec, triplet, probs)
        per_view = cross_view_loss(beliefs, upper, reduction="none").mean(dim=(-2, -1))[0]
        uniform, _ = triplet_cross_loss(data, spec.model_copy(update={"unlabeled_target_weight": "uniform"}),
                                        triplet, probs)
    expected = (per_view[0] + 0.5 * per_view[1] + 0.5 * per_view[2]) / 3
    assert torch.allclose(loss.detach(), expected)
    assert torch.allclose(uniform, per_view.mean())
    assert not torch.allclose(loss.detach(), uniform)


def test_binary_unlabeled_bound_needs_source_push_labeled(rig_dir):
    """A binary bound has no gradient: with source_push "all" it would silently act as
    "labeled", so the combination is rejected, naming both fields."""
    with pytest.raises(SpecError) as caught:
        tiny_spec(rig_dir, unlabeled_bound="binary", source_push="all")
    assert "unlabeled_bound" in str(caught.value) and "source_push" in str(caught.value)


def test_compare_keeps_a_finished_run_only_when_its_spec_is_unchanged(rig_dir, tmp_path):
    """Rerunning a grid into the same folder keeps runs of the same spec and retrains those whose
    spec changed, so a table never mixes results of other settings."""
    from crossview.compare import run_grid

    base = tiny_spec(rig_dir, iterations=3, eval_interval=3, record_views=0)
    messages = []
    run_grid(base, ["no_aug", "cross"], [2], tmp_path, pool="all", progress=False, log=messages.append)
    assert not any("kept" in m for m in messages)

    messages.clear()
    run_grid(base, ["no_aug", "cross"], [2], tmp_path, pool="all", progress=False, log=messages.append)
    assert sum("kept finished run" in m for m in messages) == 2

    messages.clear()
    changed = base.model_copy(update={"lambda_s": 0.5})
    rows = run_grid(changed, ["no_aug", "cross"], [2], tmp_path, pool="all", progress=False, log=messages.append)
    # Any field counts, even one a method does not read: no_aug is retrained too.
    assert not any("kept finished run" in m for m in messages)
    assert sum("training it again" in m for m in messages) == 2
    saved = json.loads((tmp_path / "cross-L2" / "spec.json").read_text())
    assert saved["lambda_s"] == 0.5 and {r["method"] for r in rows} == {"no_aug", "cross"}
