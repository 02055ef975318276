"""The tests' reference renderer of crossview/masks' shapes: bitmaps placed, polygons through
pycocotools (the rasterizer crossview's must equal, issue 22), categories chosen by name."""
from __future__ import annotations

import numpy as np
from pycocotools import mask as coco_mask

from crossview.masks.types import LabeledImage


def rendered(image: LabeledImage, category: str) -> np.ndarray:
    out = np.zeros((image.height, image.width), dtype=bool)
    for shape in image.shapes:
        if shape.category != category:
            continue
        if shape.kind == "bitmap":
            h, w = shape.data.shape
            out[shape.top:shape.top + h, shape.left:shape.left + w] |= shape.data
        elif shape.kind == "polygon":
            rle = coco_mask.frPyObjects([list(shape.data)], image.height, image.width)
            out |= coco_mask.decode(coco_mask.merge(rle)).astype(bool)
        else:
            raise AssertionError(shape.kind)
    return out
