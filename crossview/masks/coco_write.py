"""COCO of predicted masks, as RLE or polygons (issue 22; ``crossview export``, the run page's
downloads, docs/labeling.md).

Every view is an image (``id``, ``file_name`` as the labeling tool knows it, ``width``,
``height``); one category, named as the tool's label is; a view whose mask has pixels gets one
annotation (``iscrowd`` 0, ``area`` its pixel count, ``bbox`` its pixel box):

- ``rle``: the compressed RLE pycocotools writes (``{"size": [H, W], "counts": str}``,
  crossview.masks.rle: tests hold it equal to pycocotools' ``encode``), so it decodes
  back bit for bit;
- ``polygons``: the mask's pixel-edge polygons, holes kept by zero-width cuts
  (:mod:`crossview.masks.polygons`, its measured tolerance: 0 pixels through pycocotools).

A view with an empty mask has no annotation, so it reads back as *unlabeled* (import it with
``--empty-means-no-subject`` to make it "labeled, no subject"): a prediction of nothing never
turns into a label that carves a visual hull to nothing by itself. (``crossview predict``'s own
predictions.json keeps an annotation for every view, as it always has.)
"""
from __future__ import annotations

import json
from typing import Iterable

import numpy as np

from crossview.masks import rle as coco_rle
from crossview.masks import bounds


def write_coco(views: Iterable[tuple[str, np.ndarray]], category: str, *, polygons: bool = False,
               classes: tuple[str, ...] = ()) -> bytes:
    """COCO JSON of (image name, bool (H, W) mask) views, one category ``category``. With
    ``classes`` (a rig of several), each view is a uint8 class map: one category per class (id k
    the class id), one annotation per class a view holds."""
    from crossview.masks.class_ids import class_parts
    from crossview.masks.polygons import mask_polygons

    names = classes or (category,)
    for name in names:
        bounds.category(name, "category")
    images, annotations = [], []
    for name, mask in views:
        height, width = np.shape(mask)
        image_id = len(images) + 1
        images.append({"id": image_id, "file_name": name, "width": int(width), "height": int(height)})
        parts = class_parts(mask, classes) if classes else [(category, np.asarray(mask, dtype=bool))]
        for class_name, part in parts:
            ys, xs = np.nonzero(part)
            if not len(xs):
                continue
            bbox = [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]
            segmentation = mask_polygons(part) if polygons else coco_rle.encode(part)
            # As text at once: all views' polygons or RLE are never held as Python objects.
            annotations.append(json.dumps({"id": len(annotations) + 1, "image_id": image_id,
                                           "category_id": names.index(class_name) + 1, "iscrowd": 0,
                                           "area": int(len(xs)), "bbox": bbox, "segmentation": segmentation},
                                          separators=(",", ":")))
    head = json.dumps({"info": {"description": "crossview predictions"}, "images": images}, separators=(",", ":"))
    tail = json.dumps([{"id": k + 1, "name": name, "supercategory": ""} for k, name in enumerate(names)],
                      separators=(",", ":"))
    return (head[:-1] + ',"annotations":[' + ",".join(annotations) + '],"categories":' + tail + "}").encode("utf-8")
