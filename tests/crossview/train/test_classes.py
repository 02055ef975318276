"""Training on a rig of several classes (docs/multiclass.md): class data, per-class bounds in the
training crops under occlusion, per-class metrics, a run end to end."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from crossview.check import cover_and_excess
from crossview.geometry.class_bounds import visible_class_maps
from crossview.train.data import load_rig_data
from crossview.train.evaluate import class_scores, evaluate
from crossview.train.method import Transfer, triplet_bounds
from crossview.train.prior import compute_priors
from crossview.train.spec import ExperimentSpec
from tests.crossview.train.runs import SIZE, run, tiny_spec

CAMERAS = 8
MIN_COVER = 0.99  # as tests/crossview/train/test_crop_bounds.py: the mask's core, a pixel eroded


@pytest.fixture(scope="module")
def group_rig(tmp_path_factory) -> Path:
    from crossview.synth import make_scene

    out = tmp_path_factory.mktemp("group") / "ring3"
    make_scene(rig="ring", cameras=CAMERAS, frames=1, size=(120, 90), seed=2, subjects=3).write(out)
    return out


@pytest.fixture(scope="module")
def pair_rig(tmp_path_factory) -> Path:
    from crossview.synth import make_scene

    out = tmp_path_factory.mktemp("pair") / "dome2"
    make_scene(rig="dome", cameras=6, frames=2, size=(96, 72), seed=3, subjects=2).write(out)
    return out


def names(count: int) -> list[str]:
    return [f"cam{i:02d}" for i in range(0, CAMERAS, CAMERAS // count)][:count]


def test_class_data_hold_class_maps_whose_union_is_the_mask(group_rig):
    data, eval_set = load_rig_data(group_rig, names(2), size=SIZE)
    assert data.classes == ("animal1", "animal2", "animal3") and data.num_classes == 3
    assert data.label_classes.dtype == torch.uint8 and int(data.label_classes.max()) == 3
    labeled = data.labeled
    assert torch.equal(data.label_classes[labeled] > 0, data.label_masks[labeled])
    assert eval_set.crop_classes.shape == eval_set.crop_masks.shape
    assert torch.equal(eval_set.crop_classes > 0, eval_set.crop_masks)
    for full, mask in zip(eval_set.full_classes, eval_set.full_masks):
        assert np.array_equal(full > 0, mask)
    targets = data.label_targets(torch.tensor([0]), torch.tensor([0]))
    assert targets.dtype == torch.long and torch.equal(targets, data.label_classes[0, :1].long())


def test_one_class_data_are_todays(rig_dir):
    data, eval_set = load_rig_data(rig_dir, ["cam00", "cam02"], size=SIZE)
    assert data.classes == () and data.label_classes is None and eval_set.crop_classes is None
    assert torch.equal(data.label_targets(torch.tensor([0]), torch.tensor([0])), data.label_masks[0, :1].long())


@pytest.mark.parametrize("labeled", [2, 4])
def test_the_prior_holds_every_class_of_every_unlabeled_view(group_rig, labeled):
    data, eval_set = load_rig_data(group_rig, names(labeled), size=SIZE)
    spec = ExperimentSpec(rig=str(group_rig), labeled_cameras=names(labeled), method="prior", input_size=SIZE)
    priors = compute_priors(data, spec, "cpu", bootstrap=None)
    covers = {}
    for k, (f, c) in enumerate(eval_set.views):
        per_class = visible_class_maps(eval_set.crop_classes[k], 3)
        for j in range(3):
            cover = cover_and_excess(per_class[j].numpy(), priors[f, c].numpy(), data.in_image[c].numpy())[0]
            if not np.isnan(cover):
                covers[(c, j + 1)] = cover
    assert len(covers) >= 2 * (CAMERAS - labeled)
    assert min(covers.values()) >= MIN_COVER, covers


def test_the_visible_masks_alone_would_carve_a_class_in_these_crops(group_rig):
    """The same hull from each class's own visible masks is no bound: occlusion in the rig's views."""
    from crossview.geometry import binary_hull

    data, eval_set = load_rig_data(group_rig, names(4), size=SIZE)
    sources = [c for c in range(CAMERAS) if data.labeled[0, c]]
    worst = 1.0
    for k, (f, c) in enumerate(eval_set.views):
        for j in range(3):
            maps = data.source_evidence(sources, data.label_classes[f, sources] == j + 1)
            hull = binary_hull(data.cameras[c], [data.cameras[s] for s in sources], maps, data.roi.as_tuple(),
                               method="direct")
            cover = cover_and_excess((eval_set.crop_classes[k] == j + 1).numpy(), hull.numpy(),
                                     data.in_image[c].numpy())[0]
            if not np.isnan(cover):
                worst = min(worst, cover)
    assert worst < 0.9, worst


def test_cross_bounds_hold_every_class_of_every_target(group_rig):
    """The truth as every view's belief (the subject probability of exact class maps): each
    triplet target's bound holds each of its classes."""
    data, eval_set = load_rig_data(group_rig, names(2), size=SIZE)
    classes = {v: eval_set.crop_classes[k] for k, v in enumerate(eval_set.views)}
    classes.update({v: data.label_classes[v] for v in data.labeled_views()})
    labeled = [c for c in range(CAMERAS) if data.labeled[0, c]]
    unlabeled = [c for c in range(CAMERAS) if not data.labeled[0, c]]
    triplets = [[(0, labeled[k % 2]), (0, c), (0, unlabeled[(k + 3) % len(unlabeled)])] for k, c in enumerate(unlabeled)]
    probs = torch.stack([torch.stack([(classes[v] > 0).float() for v in t]) for t in triplets])
    spec = ExperimentSpec(rig=str(group_rig), labeled_cameras=names(2), input_size=SIZE)
    _, upper, _ = triplet_bounds(data, triplets, probs, spec.cross_supervision, threshold=spec.prior_threshold,
                                 transfer=Transfer.of(spec))
    covers = []
    for k, tri in enumerate(triplets):
        for t, v in enumerate(tri):
            for j in range(3):
                cover = cover_and_excess((classes[v] == j + 1).numpy(), upper[k, t].detach().numpy() >= 0.5,
                                         data.in_image[v[1]].numpy())[0]
                if not np.isnan(cover):
                    covers.append(cover)
    assert len(covers) >= 3 * len(triplets)
    assert min(covers) >= MIN_COVER, sorted(covers)[:5]


def test_class_scores_by_hand():
    truth = np.array([[0, 1, 1], [2, 2, 0]])
    pred = np.array([[0, 1, 2], [2, 0, 0]])
    ious, acc = class_scores(pred, truth, 3)
    assert ious == [0.5, 1 / 3, 1.0]  # class 3 absent from both scores 1, as an empty mask
    assert acc == pytest.approx(4 / 6)
    ious, acc = class_scores(pred, truth, 2, counted=np.array([[True, True, False], [True, False, True]]))
    assert ious == [1.0, 1.0] and acc == 1.0


class Oracle(torch.nn.Module):
    """A 'network' whose logits are the one-hot of given class maps (F, C, S, S), found by image."""

    def __init__(self, data, maps: torch.Tensor, num_classes: int):
        super().__init__()
        F, C = data.labeled.shape
        self.table = {data.images[f, c].numpy().tobytes(): maps[f, c] for f in range(F) for c in range(C)}
        self.k = num_classes
        self.weight = torch.nn.Parameter(torch.zeros(()))

    def forward(self, images):
        found = [self.table[(img * 255).round().to(torch.uint8).numpy().tobytes()] for img in images]
        one_hot = torch.nn.functional.one_hot(torch.stack(found).long(), self.k + 1)
        return 20.0 * one_hot.permute(0, 3, 1, 2).float()


def test_evaluate_scores_a_perfect_prediction_one_per_class_and_a_swap_zero(pair_rig):
    data, eval_set = load_rig_data(pair_rig, ["cam00", "cam03"], size=SIZE)
    F, C = data.labeled.shape
    truth = torch.zeros((F, C, SIZE, SIZE), dtype=torch.uint8)
    for k, v in enumerate(eval_set.views):
        truth[v] = eval_set.crop_classes[k]
    metrics = evaluate(Oracle(data, truth, 2), data, eval_set, "cpu")["overall"]
    assert metrics["iou"] == 1.0 and metrics["pixel_acc"] == 1.0
    assert metrics["iou/animal1"] == metrics["iou/animal2"] == 1.0
    # Mapped back from 48 px crops to the full image: the small subjects' edges blur, no more.
    assert metrics["iou_full"] > 0.6 and metrics["pixel_acc_full"] > 0.98
    swapped = torch.where(truth > 0, 3 - truth.int(), 0).to(torch.uint8)
    metrics = evaluate(Oracle(data, swapped, 2), data, eval_set, "cpu")["overall"]
    assert metrics["iou/animal1"] < 0.05 and metrics["iou/animal2"] < 0.05
    assert set(metrics) == {"iou", "pixel_acc", "iou_full", "pixel_acc_full", "iou/animal1", "iou/animal2",
                            "iou_full/animal1", "iou_full/animal2", "views"}


@pytest.mark.parametrize("method", ["no_aug", "cross"])
def test_a_class_run_trains_k_plus_one_outputs_and_reports_each_class(pair_rig, tmp_path, method):
    from crossview.train.checkpoint import load_checkpoint
    from crossview.train.offline import run_offline

    spec = tiny_spec(pair_rig, method=method, labeled_cameras=["cam00", "cam03"], iterations=6, eval_interval=6,
                     checkpoint_interval=6, log_interval=6)
    result = run_offline(spec, tmp_path / method, progress=False)
    overall = result.metrics["overall"]
    assert np.isclose(overall["iou"], (overall["iou/animal1"] + overall["iou/animal2"]) / 2)
    summary = json.loads((tmp_path / method / "result.json").read_text())
    assert set(summary["per_camera"]) == {"cam01", "cam02", "cam04", "cam05"}
    assert "iou/animal2" in summary["per_camera"]["cam01"]
    ckpt = load_checkpoint(tmp_path / method / "checkpoint.pt")
    assert ckpt["model"]["config"]["kwargs"] == {"num_classes": 3}
    assert ckpt["extra"]["classes"] == ["animal1", "animal2"]
    if method == "cross":
        assert all("loss/cross" in row for row in result.losses)


def test_predictions_of_a_class_run_are_class_maps_of_the_rig_folder(pair_rig, tmp_path):
    import cv2

    from crossview.masks.rle import decode as rle_decode
    from crossview.predict import predict_rig
    from crossview.train.checkpoint import load_checkpoint
    from crossview.train.offline import run_offline

    spec = tiny_spec(pair_rig, method="no_aug", labeled_cameras=["cam00", "cam03"], iterations=4, eval_interval=4,
                     checkpoint_interval=4, log_interval=4)
    run_offline(spec, tmp_path / "run", progress=False)
    checkpoint = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    export = predict_rig(checkpoint, pair_rig, tmp_path / "export", progress=False)
    coco = json.loads((export / "predictions.json").read_text())
    assert [c["name"] for c in coco["categories"]] == ["animal1", "animal2"]
    assert len(coco["images"]) == 6 * 2 and len(coco["annotations"]) == 2 * len(coco["images"])
    image = coco["images"][0]
    labels = cv2.imread(str(export / "masks" / image["file_name"]), cv2.IMREAD_UNCHANGED)
    assert labels.dtype == np.uint8 and labels.shape == (72, 96) and int(labels.max()) <= 2
    for ann in coco["annotations"][:2]:
        assert ann["image_id"] == image["id"]
        assert np.array_equal(rle_decode(ann["segmentation"]), labels == ann["category_id"])
    with pytest.raises(ValueError, match="threshold"):
        predict_rig(checkpoint, pair_rig, tmp_path / "export2", progress=False, threshold=0.3)
