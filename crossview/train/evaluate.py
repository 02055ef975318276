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
"""
from __future__ import annotations

from collections import defaultdict
from typing import Sequence

import numpy as np
import torch

from crossview.geometry import crop_homography
from crossview.train.data import EvalSet, MultiviewData


def predict_probs(model: torch.nn.Module, data: MultiviewData, views: Sequence[tuple[int, int]],
                  device, batch: int = 16) -> torch.Tensor:
    """Foreground probabilities (V, S, S) float32 on the CPU for (frame, camera) views."""
    was_training = model.training
    model.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(views), batch):
            chunk = views[i:i + batch]
            f = torch.tensor([v[0] for v in chunk])
            c = torch.tensor([v[1] for v in chunk])
            images = data.images[f, c].to(device=device, dtype=torch.float32) / 255.0
            out.append(torch.softmax(model(images), dim=1)[:, 1].float().cpu())
    model.train(was_training)
    if not out:
        return torch.zeros((0, data.size, data.size))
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
