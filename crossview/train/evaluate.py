"""Evaluation on held-out views: foreground IoU and pixel accuracy.

Metrics are computed per view and averaged: ``iou`` is the mean over evaluation views of the
foreground IoU |P & G| / |P | G| (1 when both are empty), ``pixel_acc`` the mean share of pixels
whose foreground/background label is right. Both in crop coordinates (network resolution) and in
full-image coordinates (the prediction mapped back through the inverse crop; outside the crop
counts as background). Which pixels count:

- ``iou``, ``pixel_acc``: the crop's pixels whose center lies inside the original image
  (``MultiviewData.in_image``); a crop's padding beyond the image is neither prediction nor
  truth (it would count as right background wherever the ROI's projection leaves the image);
- ``iou_full``, ``pixel_acc_full``: every pixel of the original (undistorted) image;
- neither counts a view's ignored pixels (its ``<frame>.ignore.png``, docs/training.md
  "Ignored pixels"): there the truth is unknown, so no prediction there is right or wrong.

A rig of K >= 2 subject classes (docs/multiclass.md) is scored on its class maps: the predicted
class of a pixel is the argmax over background and the K classes; ``iou/<class>`` is that
class's IoU (1 when both are empty), ``iou`` the mean of the K, ``pixel_acc`` the share of
pixels whose class (background included) is right, and the same with ``_full`` on the full
image (outside the crop is background). The views' means, as for one class, whose keys and
values stay exactly today's.
"""
from __future__ import annotations

from collections import defaultdict
from typing import Sequence

import numpy as np
import torch

from crossview.classes import class_names
from crossview.geometry import crop_homography
from crossview.geometry.class_bounds import subject_probability
from crossview.train.data import EvalSet, MultiviewData


def predict_probs(model: torch.nn.Module, data: MultiviewData, views: Sequence[tuple[int, int]],
                  device, batch: int = 16) -> torch.Tensor:
    """Foreground probabilities (V, S, S) float32 on the CPU for (frame, camera) views (several
    classes: the subject probability, the sum over the classes)."""
    return subject_probability(predict_class_probs(model, data, views, device, batch))


def predict_class_probs(model: torch.nn.Module, data: MultiviewData, views: Sequence[tuple[int, int]],
                        device, batch: int = 16) -> torch.Tensor:
    """Class probabilities (V, K+1, S, S) float32 on the CPU (channel 0 background)."""
    was_training = model.training
    model.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(views), batch):
            chunk = views[i:i + batch]
            f = torch.tensor([v[0] for v in chunk])
            c = torch.tensor([v[1] for v in chunk])
            images = data.images[f, c].to(device=device, dtype=torch.float32) / 255.0
            out.append(torch.softmax(model(images), dim=1).float().cpu())
    model.train(was_training)
    if not out:
        return torch.zeros((0, data.num_classes + 1, data.size, data.size))
    return torch.cat(out)


def uncrop_probability(prob: np.ndarray, box, full_size: tuple[int, int]) -> np.ndarray:
    """Map a crop-resolution map back to the full image (bilinear; 0 outside the crop)."""
    import cv2

    H = crop_homography(box, prob.shape[0])
    w, h = full_size
    return cv2.warpAffine(prob.astype(np.float32), H[:2], (w, h),
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def mask_scores(pred: np.ndarray, truth: np.ndarray, counted: np.ndarray | None = None) -> tuple[float, float]:
    """(foreground IoU, pixel accuracy) of two bool maps, over the pixels ``counted`` (default all)."""
    if counted is not None:
        counted = np.asarray(counted, dtype=bool)
        pred, truth = pred[counted], truth[counted]
    inter = np.logical_and(pred, truth).sum()
    union = np.logical_or(pred, truth).sum()
    iou = 1.0 if union == 0 else inter / union
    acc = float((pred == truth).mean()) if pred.size else 1.0
    return float(iou), acc


def evaluate(model: torch.nn.Module, data: MultiviewData, eval_set: EvalSet, device,
             threshold: float = 0.5) -> dict:
    """Scores on every evaluation view: {"overall": {...}, "per_camera": {name: {...}}}.

    Keys: ``iou``, ``pixel_acc`` (crop coordinates, image pixels only) and ``iou_full``,
    ``pixel_acc_full`` (every pixel of the full image); see the module docstring.
    """
    if eval_set.crop_classes is not None:
        return evaluate_classes(model, data, eval_set, device)
    probs = predict_probs(model, data, eval_set.views, device)
    per_camera: dict[str, list] = defaultdict(list)
    rows = []
    for k, (f, c) in enumerate(eval_set.views):
        prob = probs[k].numpy()
        crop_ignored, full_ignored = eval_set.ignored(k)
        counted = data.in_image_of(c).numpy()
        if crop_ignored is not None:
            counted = counted & ~crop_ignored
        crop_iou, crop_acc = mask_scores(prob > threshold, eval_set.crop_masks[k].numpy(), counted)
        full_cam = data.full_cameras[c]
        full = uncrop_probability(prob, data.boxes[c], (full_cam.width, full_cam.height))
        full_iou, full_acc = mask_scores(full > threshold, eval_set.full_masks[k],
                                         None if full_ignored is None else ~full_ignored)
        row = (crop_iou, crop_acc, full_iou, full_acc)
        rows.append(row)
        per_camera[data.camera_names[c]].append(row)
    keys = ("iou", "pixel_acc", "iou_full", "pixel_acc_full")

    def summarise(values):
        arr = np.asarray(values)
        return {k: float(arr[:, i].mean()) for i, k in enumerate(keys)} | {"views": len(values)}

    if not rows:
        return {"overall": {}, "per_camera": {}}
    return {"overall": summarise(rows), "per_camera": {n: summarise(v) for n, v in sorted(per_camera.items())}}


def class_scores(pred: np.ndarray, truth: np.ndarray, num_classes: int,
                 counted: np.ndarray | None = None) -> tuple[list[float], float]:
    """(IoU of each class 1..K, pixel accuracy over every class) of two class maps, over the
    pixels ``counted`` (default all); a class absent from both scores 1, as an empty mask."""
    if counted is not None:
        counted = np.asarray(counted, dtype=bool)
        pred, truth = pred[counted], truth[counted]
    ious = [mask_scores(pred == k, truth == k)[0] for k in range(1, num_classes + 1)]
    acc = float((pred == truth).mean()) if pred.size else 1.0
    return ious, acc


def uncrop_class_probs(probs: np.ndarray, box, full_size: tuple[int, int]) -> np.ndarray:
    """(K+1, S, S) class probabilities mapped back to the full image, (K+1, H, W): outside the
    crop the background is certain (1) and every class 0, as one class's uncrop."""
    full = np.stack([uncrop_probability(p, box, full_size) for p in probs])
    full[0] += 1.0 - full.sum(axis=0)  # the crop's border blends towards background, never a class
    return full


def evaluate_classes(model: torch.nn.Module, data: MultiviewData, eval_set: EvalSet, device) -> dict:
    """:func:`evaluate` of a rig of K >= 2 classes (module docstring): per-class IoU and their
    mean, pixel accuracy over the classes, in crop and full-image coordinates."""
    names = class_names(data.classes)
    K = len(names)
    probs = predict_class_probs(model, data, eval_set.views, device)
    per_camera: dict[str, list] = defaultdict(list)
    rows = []
    for k, (f, c) in enumerate(eval_set.views):
        prob = probs[k].numpy()
        crop_ignored, full_ignored = eval_set.ignored(k)
        counted = data.in_image_of(c).numpy()
        if crop_ignored is not None:
            counted = counted & ~crop_ignored
        crop_ious, crop_acc = class_scores(prob.argmax(axis=0), eval_set.crop_classes[k].numpy(), K, counted)
        full_cam = data.full_cameras[c]
        full = uncrop_class_probs(prob, data.boxes[c], (full_cam.width, full_cam.height)).argmax(axis=0)
        full_ious, full_acc = class_scores(full, eval_set.full_classes[k], K,
                                           None if full_ignored is None else ~full_ignored)
        row = [float(np.mean(crop_ious)), crop_acc, float(np.mean(full_ious)), full_acc, *crop_ious, *full_ious]
        rows.append(row)
        per_camera[data.camera_names[c]].append(row)
    keys = ("iou", "pixel_acc", "iou_full", "pixel_acc_full") + tuple(f"iou/{n}" for n in names) \
        + tuple(f"iou_full/{n}" for n in names)

    def summarise(values):
        arr = np.asarray(values)
        return {key: float(arr[:, i].mean()) for i, key in enumerate(keys)} | {"views": len(values)}

    if not rows:
        return {"overall": {}, "per_camera": {}}
    return {"overall": summarise(rows), "per_camera": {n: summarise(v) for n, v in sorted(per_camera.items())}}
