"""LabeledImage -> ViewMask: what an export's image means for training, decided once for every reader.

- **The category** is chosen by name for the whole export (:func:`choose_category`): the one
  named, which must be one of the export's; by default the only one; with several and none
  named, an error that lists them. Categories are never merged.
- **Void** categories (named ``void`` or ``ignore``, any case: :func:`is_void`) are never the
  subject: their pixels are *ignored* (``ViewMask.ignore``), and win over the subject where
  shapes of both cover a pixel, as a VOC void border around an object does.
- **Unlabeled is not empty**: an image the tool lists with no shapes and does not mark as
  labeled (``annotated`` false: CVAT's COCO export lists every image of a task) makes no mask
  at all (:func:`render` returns None), unless the upload says empty means no subject
  (``empty_means_no_subject=True``: the frames are truly empty). An annotated image with shapes
  of other categories only is labeled and has no subject.

Decoding happens here, one image at a time, one shape at a time (docs/security/memory.md).
"""
from __future__ import annotations

from typing import Iterable

import numpy as np

from crossview.errors import MaskFormatError
from crossview.masks.rle import counts_to_mask, polygon_mask, rle_counts
from crossview.masks.types import LabeledImage, Shape, ViewMask
from crossview.names import shown

VOID_NAMES = ("void", "ignore")


def is_void(category: str) -> bool:
    """A category whose pixels no loss or metric counts: ``void`` or ``ignore``, any case."""
    return category.strip().lower() in VOID_NAMES


def export_categories(images: Iterable[LabeledImage]) -> list[str]:
    """Every category of an export, declared or used by a shape, in order of first mention."""
    seen: dict[str, None] = {}
    for image in images:
        for name in image.categories:
            seen.setdefault(name, None)
        for shape in image.shapes:
            seen.setdefault(shape.category, None)
    return list(seen)


def _listed(names: Iterable[str]) -> str:
    return ", ".join(repr(shown(n)) for n in names)


def choose_category(images: Iterable[LabeledImage], category: str | None, what: str) -> str | None:
    """The category whose shapes are the subject: ``category`` when given (one of the export's,
    not a void one), else the export's only non-void category; None when the export has none
    (every image is then unlabeled, or empty where empty means no subject). MaskFormatError
    naming ``what`` (the file) and listing the categories otherwise."""
    names = export_categories(images)
    subjects = [n for n in names if not is_void(n)]
    if category is not None:
        if is_void(category):
            raise MaskFormatError(f"{what}: category {shown(category)!r} is a void category (its pixels are "
                                  f"ignored, never the subject); the file's categories: {_listed(subjects) or 'none'}")
        if category not in subjects:
            raise MaskFormatError(f"{what}: category {shown(category)!r} is not one of the file's categories: "
                                  f"{_listed(subjects) or 'none'}")
        return category
    if len(subjects) > 1:
        raise MaskFormatError(f"{what}: the file has {len(subjects)} categories ({_listed(subjects)}); choose the "
                              f"subject's with category")
    return subjects[0] if subjects else None


def _shape_pixels(shape: Shape, height: int, width: int, where: str) -> np.ndarray:
    if shape.kind == "rle":
        return counts_to_mask(rle_counts(shape.data), height, width)
    if shape.kind == "polygon":
        return polygon_mask(shape.data, height, width)
    if shape.kind == "bitmap":
        bitmap = np.asarray(shape.data, dtype=bool)
        h, w = bitmap.shape
        if shape.left < 0 or shape.top < 0 or shape.left + w > width or shape.top + h > height:
            raise MaskFormatError(f"{where}: a {w}x{h} mask at ({shape.left}, {shape.top}) leaves the "
                                  f"{width}x{height} image")
        canvas = np.zeros((height, width), bool)
        canvas[shape.top:shape.top + h, shape.left:shape.left + w] = bitmap
        return canvas
    raise MaskFormatError(f"{where}: unknown shape kind {shape.kind!r}")  # a reader's bug, said plainly


shape_pixels = _shape_pixels  # one shape's bool (H, W) pixels, for the class maps (crossview/masks/class_ids.py)


def render(image: LabeledImage, category: str | None, *, empty_means_no_subject: bool = False) -> ViewMask | None:
    """The image's mask for ``category`` (from :func:`choose_category`), decoded now; None when
    the image is unlabeled (no shapes, not annotated, and empty does not mean no subject)."""
    if not image.annotated and not image.shapes and not empty_means_no_subject:
        return None
    subject = np.zeros((image.height, image.width), bool)
    ignore = None
    for shape in image.shapes:
        if shape.category == category:
            subject |= _shape_pixels(shape, image.height, image.width, image.where)
        elif is_void(shape.category):
            pixels = _shape_pixels(shape, image.height, image.width, image.where)
            ignore = pixels if ignore is None else ignore | pixels
    if ignore is not None:
        subject &= ~ignore  # void is never subject
    return ViewMask(subject, ignore)
