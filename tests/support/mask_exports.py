"""Mask exports written to the tools' documented formats, for the library's and the API's tests.

- COCO (cocodataset.org "Data format"): ``images``, ``annotations`` (RLE compressed or not,
  polygons), ``categories``; laid out as CVAT's "COCO 1.0" export of a video task lays it out:
  every image of the task listed, annotated or not, named ``<task>/<camera>/frame_000012.PNG``.
- A palette PNG (PNG specification, colour type 3: IHDR, PLTE, IDAT, IEND) as VOC's
  SegmentationClass has them: index 0 background, 1.. classes, 255 the void border around each
  object. Written here byte by byte, not by the code under test.
"""
from __future__ import annotations

import json
import struct
import zlib

import numpy as np

from crossview.masks.rle import counts_to_string, mask_to_counts

VOID = 255


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def voc_palette() -> bytes:
    """VOC's colour map: index i's colour from the bits of i (index 255: 224, 224, 192)."""
    colours = []
    for i in range(256):
        r = g = b = 0
        c = i
        for j in range(8):
            r |= ((c >> 0) & 1) << (7 - j)
            g |= ((c >> 1) & 1) << (7 - j)
            b |= ((c >> 2) & 1) << (7 - j)
            c >>= 3
        colours.append(bytes((r, g, b)))
    return b"".join(colours)


def palette_png(indices: np.ndarray) -> bytes:
    """An 8-bit palette PNG of the (H, W) uint8 class indices, VOC's colours."""
    height, width = indices.shape
    raw = b"".join(b"\x00" + bytes(row) for row in np.asarray(indices, np.uint8))  # filter 0 per row
    header = struct.pack(">IIBBBBB", width, height, 8, 3, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + _chunk(b"PLTE", voc_palette())
            + _chunk(b"IDAT", zlib.compress(raw, 9)) + _chunk(b"IEND", b""))


def void_border(mask: np.ndarray, width: int = 2) -> np.ndarray:
    """The band of ``width`` pixels around ``mask``'s outline (inside and out): VOC's void."""
    import cv2

    kernel = np.ones((2 * width + 1, 2 * width + 1), np.uint8)
    m = mask.astype(np.uint8)
    return (cv2.dilate(m, kernel) > 0) & ~(cv2.erode(m, kernel) > 0)


def voc_indices(subject: np.ndarray, other: np.ndarray | None = None) -> np.ndarray:
    """Class indices: 1 where ``subject``, 2 where ``other``, 255 on both's void borders."""
    indices = np.zeros(subject.shape, np.uint8)
    indices[subject] = 1
    border = void_border(subject)
    if other is not None:
        indices[other] = 2
        border |= void_border(other)
    indices[border] = VOID
    return indices


def rectangle(x0: float, y0: float, x1: float, y1: float) -> list[float]:
    return [x0, y0, x1, y0, x1, y1, x0, y1]


def cvat_coco(masks: dict[str, np.ndarray], *, frames=(0, 1), annotated_frame: int = 0,
              task: str = "task_7") -> dict:
    """A CVAT-style COCO export of a video task per camera of ``masks`` (camera -> its frame-0
    subject): every frame listed; only ``annotated_frame`` annotated, each camera's subject as
    category "monkey" (compressed RLE, uncompressed counts, or a polygon by turns), one camera
    with a "person" box too, and one with a "void" band across its polygon."""
    height, width = next(iter(masks.values())).shape
    doc = {"info": {"description": "CVAT export"}, "licenses": [],
           "categories": [{"id": 1, "name": "monkey", "supercategory": ""},
                          {"id": 2, "name": "person", "supercategory": ""},
                          {"id": 3, "name": "void", "supercategory": ""}],
           "images": [], "annotations": []}
    for k, (camera, subject) in enumerate(masks.items()):
        for frame in frames:
            image_id = len(doc["images"]) + 1
            doc["images"].append({"id": image_id, "width": width, "height": height, "license": 0,
                                  "file_name": f"{task}/{camera}/frame_{frame:06d}.PNG"})
            if frame != annotated_frame:
                continue
            style = k % 3
            if style == 0:
                seg = {"size": [height, width], "counts": counts_to_string(mask_to_counts(subject))}
            elif style == 1:
                seg = [rectangle(10.5, 8.25, 40.75, 30.5)]
            else:
                seg = {"size": [height, width], "counts": mask_to_counts(subject)}
            doc["annotations"].append({"id": len(doc["annotations"]) + 1, "image_id": image_id, "category_id": 1,
                                       "segmentation": seg, "iscrowd": int(style != 1), "area": 0, "bbox": [0] * 4})
            if style == 0:
                doc["annotations"].append({"id": len(doc["annotations"]) + 1, "image_id": image_id,
                                           "category_id": 2, "segmentation": [rectangle(1, 1, 6, 5)],
                                           "iscrowd": 0, "area": 20, "bbox": [1, 1, 5, 4]})
            if style == 1:
                band = np.zeros((height, width), bool)
                band[:, 20:24] = True
                doc["annotations"].append({"id": len(doc["annotations"]) + 1, "image_id": image_id,
                                           "category_id": 3, "iscrowd": 1, "area": 0, "bbox": [0] * 4,
                                           "segmentation": {"size": [height, width],
                                                            "counts": counts_to_string(mask_to_counts(band))}})
    return doc


def expected_monkey(masks: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """What :func:`cvat_coco` means for category "monkey": each camera's subject (pycocotools'
    fill of the polygon camera, less its void band)."""
    from pycocotools import mask as coco_mask

    out = {}
    for k, (camera, subject) in enumerate(masks.items()):
        height, width = subject.shape
        if k % 3 == 1:
            filled = coco_mask.decode(coco_mask.merge(coco_mask.frPyObjects([rectangle(10.5, 8.25, 40.75, 30.5)],
                                                                            height, width))).astype(bool)
            filled[:, 20:24] = False
            out[camera] = filled
        else:
            out[camera] = subject
    return out


def coco_bytes(doc: dict) -> bytes:
    return json.dumps(doc).encode()
