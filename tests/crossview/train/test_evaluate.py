"""Evaluation on held-out views: foreground IoU and pixel accuracy, in crops and full images."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from crossview.train.evaluate import evaluate, mask_scores, predict_probs
from tests.crossview.train.runs import SIZE, load, tiny_spec


def test_mask_scores_are_iou_and_pixel_accuracy():
    pred = np.array([[1, 1, 0, 0]], bool)
    truth = np.array([[0, 1, 1, 0]], bool)
    assert mask_scores(pred, truth) == (pytest.approx(1 / 3), 0.5)
    assert mask_scores(truth, truth) == (1.0, 1.0)
    empty = np.zeros((2, 2), bool)
    assert mask_scores(empty, empty) == (1.0, 1.0)  # nothing to find, nothing found
    assert mask_scores(~empty, empty) == (0.0, 0.0)


class Constant(torch.nn.Module):
    """Predicts one class everywhere (logits (B, 2, H, W))."""

    def __init__(self, foreground: bool):
        super().__init__()
        self.foreground = foreground

    def forward(self, images):
        logits = torch.zeros((images.shape[0], 2, *images.shape[-2:]))
        logits[:, 1 if self.foreground else 0] = 5.0
        return logits


def test_evaluate_averages_the_views_scores_in_crops_and_full_images(rig_dir):
    """All-background predictions: IoU 0 on each view that has a subject, and pixel accuracy
    its share of background, in the crop and in the full image; per camera the same."""
    data, eval_set = load(tiny_spec(rig_dir))
    scores = evaluate(Constant(foreground=False), data, eval_set, "cpu")
    crops, fulls = eval_set.crop_masks.numpy(), eval_set.full_masks
    assert scores["overall"]["views"] == len(eval_set.views) == 6
    assert scores["overall"]["iou"] == pytest.approx(np.mean([0.0 if m.any() else 1.0 for m in crops]))
    assert scores["overall"]["pixel_acc"] == pytest.approx(np.mean([1 - m.mean() for m in crops]))
    assert scores["overall"]["pixel_acc_full"] == pytest.approx(np.mean([1 - m.mean() for m in fulls]))
    assert set(scores["per_camera"]) == {"cam01", "cam03", "cam05"}
    cam01 = [k for k, (f, c) in enumerate(eval_set.views) if c == 1]
    assert scores["per_camera"]["cam01"]["pixel_acc"] == pytest.approx(np.mean([1 - crops[k].mean() for k in cam01]))
    assert scores["per_camera"]["cam01"]["views"] == 2

    everywhere = evaluate(Constant(foreground=True), data, eval_set, "cpu")["overall"]
    assert everywhere["pixel_acc"] == pytest.approx(np.mean([m.mean() for m in crops]))
    assert everywhere["iou"] == pytest.approx(np.mean([m.mean() for m in crops]))
    assert evaluate(Constant(False), data, type(eval_set)([], eval_set.crop_masks[:0], []), "cpu") == \
        {"overall": {}, "per_camera": {}}


def test_predict_probs_keeps_the_models_mode_and_batches_views(rig_dir):
    data, _ = load(tiny_spec(rig_dir))
    model = Constant(foreground=True).train()
    probs = predict_probs(model, data, [(0, c) for c in range(6)] + [(1, 0)], "cpu", batch=4)
    assert probs.shape == (7, SIZE, SIZE) and model.training
    assert torch.allclose(probs, torch.full_like(probs, torch.sigmoid(torch.tensor(5.0)).item()))
