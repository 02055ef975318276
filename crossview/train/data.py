"""Training data: every frame x camera of a rig folder, cropped to the network input.

Each camera's crop box comes from projecting the rig's ROI (docs/architecture.md): the ROI is static, so the
crop, and hence the cropped camera, is one per camera for the whole stream.

Three disjoint roles, fixed by the experiment, never by the masks themselves:
- labeled views: masks of the labeled cameras; the only masks any loss ever sees;
- evaluation views: masks of every other camera, kept in :class:`EvalSet`, which the training
  loop only hands to the evaluator (blanking them cannot change a single training loss);
- unlabeled views: every view without a training mask (evaluation views included: their images
  are unlabeled data, only their masks are held out).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from crossview.formats.rig_folder import RigFolder
from crossview.geometry import ROI, Camera, crop_image
from crossview.geometry.hull import may_be_subject
from crossview.geometry.roi import crop_box, crop_in_image, estimate_roi


@dataclass
class EvalSet:
    """Held-out masks: crop-resolution (V, S, S) bool and full-resolution per view."""

    views: list[tuple[int, int]]                 # (frame index, camera index)
    crop_masks: torch.Tensor                     # (V, S, S) bool
    full_masks: list[np.ndarray] = field(default_factory=list)  # each (H, W) bool
    # Ignored pixels (no metric counts them), per view: None for a view without, and both None
    # when no view has any (every metric then runs exactly as before ignore masks existed).
    crop_ignore: list[np.ndarray | None] | None = None   # each (S, S) bool or None
    full_ignore: list[np.ndarray | None] | None = None   # each (H, W) bool or None
    # A rig of K >= 2 classes (docs/multiclass.md): each view's class map (0 background, 1..K),
    # crop and full; None for one class (crop_masks and full_masks are then the whole truth,
    # and for classes they stay the union of the classes).
    crop_classes: torch.Tensor | None = None             # (V, S, S) uint8
    full_classes: list[np.ndarray] | None = None         # each (H, W) uint8

    def ignored(self, k: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(crop, full) ignored pixels of evaluation view ``k``, None where it has none."""
        if self.crop_ignore is None:
            return None, None
        return self.crop_ignore[k], self.full_ignore[k]

    @classmethod
    def empty(cls, size: int) -> "EvalSet":
        """No evaluation views (a run that evaluates nothing, e.g. the prior's bootstrap model)."""
        return cls([], torch.zeros((0, size, size), dtype=torch.bool), [])


@dataclass
class MultiviewData:
    """Images and training masks of a rig at network resolution.

    images: (F, C, 3, S, S) uint8; label_masks: (F, C, S, S) bool, meaningful where
    ``labeled[f, c]``; cameras: the cropped cameras (network resolution), one per camera;
    full_cameras: the original (undistorted) cameras; boxes: crop boxes in original pixels;
    in_image: (C, S, S) bool, the crop pixels whose center lies inside the original image and,
    for a camera with distortion, that its undistorted image holds (None: all of them). The rest is padding, which is no evidence (docs/architecture.md): a source map
    holds 1 there (:meth:`source_evidence`) and no metric counts it.
    label_ignore: (F, C, S, S) bool, the labeled views' ignored pixels (a void border, a "void"
    category: docs/training.md "Ignored pixels"), or None when no labeled view has any (then
    every loss runs exactly as before ignore masks existed). An ignored pixel is unknown: no
    loss counts it, and as a transfer or hull source it may be subject (:meth:`label_beliefs`).
    classes: the rig's subject classes (``Rig.classes``; () is one class). With K >= 2,
    label_classes (F, C, S, S) uint8 holds the labeled views' class maps (0 background, 1..K)
    and label_masks their union, which is what every transfer and hull source is for every
    class (crossview.geometry.class_bounds, docs/multiclass.md); None for one class.
    """

    frames: list[int]
    camera_names: list[str]
    cameras: list[Camera]
    full_cameras: list[Camera]
    boxes: list[tuple[float, float, float, float]]
    roi: ROI
    images: torch.Tensor
    label_masks: torch.Tensor
    labeled: torch.Tensor                        # (F, C) bool
    labeled_cameras: list[str]
    in_image: torch.Tensor | None = None
    label_ignore: torch.Tensor | None = None
    classes: tuple[str, ...] = ()
    label_classes: torch.Tensor | None = None

    @property
    def size(self) -> int:
        return self.images.shape[-1]

    @property
    def num_classes(self) -> int:
        """K, the subject classes (1 for a rig that names none)."""
        return max(1, len(self.classes))

    def label_targets(self, frames, cameras) -> torch.Tensor:
        """(..., S, S) long: the labeled loss's targets, class ids (one class: 0 / 1)."""
        if self.label_classes is None:
            return self.label_masks[frames, cameras].long()
        return self.label_classes[frames, cameras].long()

    def in_image_of(self, cameras) -> torch.Tensor:
        """(..., S, S) bool in-image pixels of camera indices ``cameras`` (an int, list or tensor)."""
        index = torch.as_tensor(cameras, dtype=torch.long)
        if self.in_image is None:
            return torch.ones((*index.shape, self.size, self.size), dtype=torch.bool)
        return self.in_image[index]

    def source_evidence(self, cameras, maps: torch.Tensor) -> torch.Tensor:
        """``maps`` (..., S, S) of views of ``cameras`` as shape-transfer sources: 1 on padding.

        A crop's padding beyond the original image says nothing about the subject; left at the
        0 it was padded with, it would carve the subject away in every view that it sees.
        """
        return no_evidence_outside(maps, self.in_image_of(cameras))

    def label_counted(self, frames, cameras) -> torch.Tensor | None:
        """(..., S, S) bool: the pixels of views (``frames``, ``cameras``: index tensors) that a
        labeled loss counts (not ignored); None when no view has ignored pixels (all count)."""
        if self.label_ignore is None:
            return None
        return ~self.label_ignore[frames, cameras]

    def label_beliefs(self, frames, cameras) -> torch.Tensor:
        """(..., S, S) bool labels of views as shape-transfer or hull sources: subject, and
        ignored pixels too (an unknown pixel may be subject, so the hull stays an upper bound of
        the truth and never carves where the label is unknown)."""
        masks = self.label_masks[frames, cameras]
        return may_be_subject(masks, None if self.label_ignore is None else self.label_ignore[frames, cameras])

    def labeled_views(self) -> list[tuple[int, int]]:
        return [tuple(v) for v in torch.nonzero(self.labeled).tolist()]

    def unlabeled_views(self) -> list[tuple[int, int]]:
        return [tuple(v) for v in torch.nonzero(~self.labeled).tolist()]


def no_evidence_outside(maps: torch.Tensor, in_image: torch.Tensor) -> torch.Tensor:
    """``maps`` (..., H, W) with 1 (True for bool maps) wherever ``in_image`` (broadcast) is False.

    A transfer source that holds 1 at a pixel does not carve there: exactly what the transfer
    does for points outside a source's map. Gradients pass where ``in_image`` holds.
    """
    in_image = in_image.to(maps.device)
    one = torch.ones((), dtype=maps.dtype, device=maps.device)
    return torch.where(in_image, maps, one)


def load_rig_data(rig_dir: str | Path, labeled_cameras: Sequence[str], *, size: int = 200,
                  frames: Sequence[int] | None = None, crop_margin: float = 0.1,
                  crop_mode: str = "clipped", progress=None) -> tuple[MultiviewData, EvalSet]:
    """Read a rig folder into (training data, held-out evaluation set).

    ``crop_mode``: "clipped" (the square box around the ROI's projection, cut to the image) or
    "square" (the box uncut, zero-padded where it leaves the image); see
    :func:`crossview.geometry.roi.crop_box`.

    ``labeled_cameras`` must name cameras of the rig. The ROI comes from rig.json or, when it has
    none, from the visual hull of the LABELED masks only (evaluation masks never shape training).
    """
    folder = RigFolder.open(rig_dir)
    rig = folder.rig
    names = rig.names
    unknown = [c for c in labeled_cameras if c not in names]
    if unknown:
        raise ValueError(f"labeled_cameras: {unknown} not in rig {rig.name!r} (cameras: {', '.join(names)})")
    available = folder.frames()
    if frames is None:
        frames = available
    else:
        missing = sorted(set(frames) - set(available))
        if missing:
            raise ValueError(f"frames: {missing} have no image in every camera of {rig_dir}")
        frames = sorted(frames)
    if not frames:
        raise ValueError(f"frames: rig folder {rig_dir} has no frame with an image in every camera")

    # Images and masks are undistorted once, here, so everything downstream is pinhole.
    full_cameras = [cam if cam.is_pinhole else cam.replace(dist=np.zeros(0)) for cam in rig.cameras]
    roi = rig.roi
    if roi is None:
        cams, masks = [], []
        for f in frames:
            for cam in rig.cameras:
                if cam.name in labeled_cameras:
                    view = folder.read_view_mask(cam.name, f)
                    if view is not None:
                        # Ignored pixels may be subject: the ROI holds them (an upper bound).
                        m = view.subject if view.ignore is None else view.subject | view.ignore
                        m, pin = cam.undistort_mask(m.astype(np.uint8))
                        cams.append(pin)
                        masks.append(m > 0)
            if len(cams) >= 2:
                break
        if len(cams) < 2:
            raise ValueError("roi: rig.json has no ROI and fewer than two labeled masks to estimate it from")
        roi = estimate_roi(cams, masks)

    boxes = [tuple(crop_box(cam, roi, margin=crop_margin, mode=crop_mode)) for cam in full_cameras]
    cameras = [cam.cropped(box, size) for cam, box in zip(full_cameras, boxes)]
    # Image pixels: inside the original image, and held by it after undistortion.
    in_image = torch.from_numpy(np.stack([
        crop_in_image(box, size, full.width, full.height)
        & (cam.is_pinhole or crop_image(cam.undistorted_in_image().astype(np.uint8), box, size, mask=True) > 0)
        for cam, full, box in zip(rig.cameras, full_cameras, boxes)]))

    F, C = len(frames), len(names)
    images = torch.zeros((F, C, 3, size, size), dtype=torch.uint8)
    label_masks = torch.zeros((F, C, size, size), dtype=torch.bool)
    labeled = torch.zeros((F, C), dtype=torch.bool)
    eval_views, eval_crop, eval_full = [], [], []
    eval_crop_ignore, eval_full_ignore = [], []
    label_ignore = None  # allocated at the first labeled view with ignored pixels
    classes = tuple(rig.classes) if len(rig.classes) >= 2 else ()
    label_classes = torch.zeros((F, C, size, size), dtype=torch.uint8) if classes else None
    eval_crop_classes, eval_full_classes = [], []
    labeled_set = set(labeled_cameras)
    for fi, frame in enumerate(frames):
        for ci, cam in enumerate(rig.cameras):
            image, _ = cam.undistort_image(folder.read_image(cam.name, frame))
            images[fi, ci] = torch.from_numpy(np.ascontiguousarray(crop_image(image, boxes[ci], size).transpose(2, 0, 1)))
            view = folder.read_view_mask(cam.name, frame)
            if view is None:
                continue
            mask = cam.undistort_mask(view.subject.astype(np.uint8))[0] > 0
            crop_mask = torch.from_numpy(crop_image(mask.astype(np.uint8), boxes[ci], size, mask=True) > 0)
            ignore = crop_ignore = None
            if view.ignore is not None and view.ignore.any():
                # Nearest-neighbour like the mask, so subject | ignore maps exactly as the union
                # of the two maps: a pixel that is both stays both.
                ignore = cam.undistort_mask(view.ignore.astype(np.uint8))[0] > 0
                crop_ignore = crop_image(ignore.astype(np.uint8), boxes[ci], size, mask=True) > 0
            crop_classes = None
            if classes:
                # Nearest neighbour, as the mask: class ids are never blended, and their union is
                # exactly the union mask above.
                full_classes = cam.undistort_mask(folder.read_class_map(cam.name, frame))[0]
                crop_classes = crop_image(full_classes, boxes[ci], size, mask=True)
            if cam.name in labeled_set:
                label_masks[fi, ci] = crop_mask
                labeled[fi, ci] = True
                if crop_classes is not None:
                    label_classes[fi, ci] = torch.from_numpy(crop_classes)
                if crop_ignore is not None:
                    if label_ignore is None:
                        label_ignore = torch.zeros((F, C, size, size), dtype=torch.bool)
                    label_ignore[fi, ci] = torch.from_numpy(crop_ignore)
            else:
                eval_views.append((fi, ci))
                eval_crop.append(crop_mask)
                eval_full.append(mask)
                eval_crop_ignore.append(crop_ignore)
                eval_full_ignore.append(ignore)
                if crop_classes is not None:
                    eval_crop_classes.append(torch.from_numpy(crop_classes))
                    eval_full_classes.append(full_classes)
        if progress is not None:
            progress(fi + 1, F)
    data = MultiviewData(list(frames), names, cameras, full_cameras, boxes, roi, images,
                         label_masks, labeled, list(labeled_cameras), in_image, label_ignore,
                         classes, label_classes)
    crop_stack = torch.stack(eval_crop) if eval_crop else torch.zeros((0, size, size), dtype=torch.bool)
    any_ignore = any(i is not None for i in eval_crop_ignore)
    class_stack = None
    if classes:
        class_stack = torch.stack(eval_crop_classes) if eval_crop_classes else \
            torch.zeros((0, size, size), dtype=torch.uint8)
    return data, EvalSet(eval_views, crop_stack, eval_full, eval_crop_ignore if any_ignore else None,
                         eval_full_ignore if any_ignore else None,
                         class_stack, eval_full_classes if classes else None)


def color_augment(images: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Random brightness, contrast and per-channel gain on float images (B, 3, H, W) in [0, 1].

    Color only: geometric augmentation would move pixels off their cropped camera's rays and
    break the shape transfer.
    """
    B = images.shape[0]
    brightness = (torch.rand(B, 1, 1, 1, generator=generator) - 0.5) * 0.3
    contrast = 1.0 + (torch.rand(B, 1, 1, 1, generator=generator) - 0.5) * 0.4
    gain = 1.0 + (torch.rand(B, 3, 1, 1, generator=generator) - 0.5) * 0.2
    mean = images.mean(dim=(1, 2, 3), keepdim=True)
    out = ((images - mean) * contrast + mean) * gain + brightness
    return out.clamp(0.0, 1.0)
