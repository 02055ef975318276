"""The records every mask reader produces and every writer consumes (issue 22).

A labeling tool's export lists images; each image has zero or more shapes, each of a named
category. The readers (COCO, CVAT XML, Label Studio JSON, PNG folders) differ only in how they
spell this, so each turns its format into :class:`LabeledImage` records, checked (every field
bounded and named in errors) but not decoded: no pixel buffer is allocated until the caller has
matched the image to a camera of the rig and its size to the camera's.

What an image means for training is decided once, from these records, not by each reader:

- ``annotated`` is the tool's own word that someone labeled the image (it has a shape, or the
  tool marks it done/reviewed). An image listed without shapes and not marked is *unlabeled*,
  never "labeled, no subject", unless the upload says empty means no subject.
- the category a mask is made from is chosen by name (the only one by default).
- void pixels (a palette PNG's 255 border, a "void"/"ignore" category) are *ignored*: a mask of
  pixels that no loss or metric counts, never subject.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

ShapeKind = Literal["rle", "polygon", "bitmap"]


@dataclass(frozen=True)
class Shape:
    """One annotation of an image, not decoded.

    ``kind`` says what ``data`` holds:
    - ``"rle"``: COCO run lengths (column-major, first run background) covering exactly
      height * width pixels: uncompressed (list[int]) or compressed (the str pycocotools
      writes, kept as text until decoded: its counts take ten times the memory);
      ``crossview.masks.rle.rle_counts`` reads either;
    - ``"polygon"``: one polygon, a flat sequence of x, y floats in pixel coordinates (COCO's
      convention: (0, 0) is the top-left corner of the top-left pixel);
    - ``"bitmap"``: a bool (h, w) array placed at (``left``, ``top``) in the image (CVAT's and
      Label Studio's brush masks once their own RLE is decoded; small, bounded by the image).
    """

    category: str
    kind: ShapeKind
    data: object
    left: int = 0
    top: int = 0


@dataclass(frozen=True)
class LabeledImage:
    """One image of an export: where it came from, its size, its shapes, and whether it was labeled."""

    source: str  # the file name as the export spells it (shown in errors and the dry run)
    height: int
    width: int
    shapes: tuple[Shape, ...]
    annotated: bool  # the tool says someone labeled it (a shape, or marked done)
    where: str = ""  # where in the export, for errors: "images[3]", "<image id=4>", "tasks[2]"
    # Every category the export declares (COCO's "categories", CVAT's labels), in its order, used
    # or not: the category choice lists them (crossview.masks.render.choose_category).
    categories: tuple[str, ...] = ()


@dataclass(frozen=True)
class ViewMask:
    """A decoded mask of one view: subject pixels (and their classes), and pixels no loss or metric counts."""

    subject: np.ndarray  # bool (H, W): any class
    ignore: np.ndarray | None = None  # bool (H, W), or None where every pixel counts
    # A rig of several classes (crossview/masks/class_ids.py): uint8 (H, W) class ids, 0
    # background, ``subject`` their union; None for a rig of one class.
    labels: np.ndarray | None = None
    overlaps: int = 0  # pixels a later shape of another class painted over (class rigs)

    def __post_init__(self):
        if self.ignore is not None and self.ignore.shape != self.subject.shape:
            raise ValueError(f"ignore mask {self.ignore.shape} is not the subject mask's {self.subject.shape}")
        if self.labels is not None and (self.labels.shape != self.subject.shape or self.labels.dtype != np.uint8):
            raise ValueError(f"class map {self.labels.dtype} {self.labels.shape} is not uint8 {self.subject.shape}")
