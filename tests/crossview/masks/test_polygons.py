"""Masks to polygons and back through pycocotools' rasterizer: the tolerance that
crossview/masks/polygons.py documents (0 differing pixels on these masks)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from pycocotools import mask as coco_mask

from crossview.masks.polygons import mask_polygons


def rasterized(polygons: list[list[float]], height: int, width: int) -> np.ndarray:
    if not polygons:
        return np.zeros((height, width), dtype=bool)
    return coco_mask.decode(coco_mask.merge(coco_mask.frPyObjects(polygons, height, width))).astype(bool)


def blob(rng, height=120, width=160) -> np.ndarray:
    m = np.zeros((height, width), np.uint8)
    for _ in range(4):
        centre = (int(rng.integers(30, 130)), int(rng.integers(30, 90)))
        axes = (int(rng.integers(5, 30)), int(rng.integers(5, 30)))
        cv2.ellipse(m, centre, axes, float(rng.integers(0, 180)), 0, 360, 1, -1)
    cv2.circle(m, (80, 60), 6, 0, -1)  # a hole wherever a blob covers it
    m[rng.random(m.shape) < 0.01] ^= 1  # salt and pepper: one-pixel islands and holes
    return m.astype(bool)


def test_random_masks_with_holes_and_noise_come_back_exactly():
    rng = np.random.default_rng(1)
    for _ in range(20):
        mask = blob(rng)
        assert (rasterized(mask_polygons(mask), *mask.shape) == mask).all()


@pytest.mark.parametrize("name", ["ring", "nested", "diagonal", "corner pixel", "full", "two holes", "line"])
def test_edge_cases_come_back_exactly(name):
    m = np.zeros((12, 14), dtype=bool)
    if name == "ring":
        m[2:10, 2:12] = True
        m[4:8, 5:9] = False
    elif name == "nested":  # an island inside a hole inside a blob
        m[1:11, 1:13] = True
        m[3:9, 3:11] = False
        m[5:7, 6:8] = True
    elif name == "diagonal":  # 8-connected only
        for k in range(10):
            m[k, k] = True
    elif name == "corner pixel":
        m[0, 0] = m[11, 13] = True
    elif name == "full":
        m[:] = True
    elif name == "two holes":
        m[1:11, 1:13] = True
        m[3:5, 3:5] = m[6:9, 8:11] = False
    elif name == "line":
        m[5, :] = True
    polygons = mask_polygons(m)
    assert (rasterized(polygons, *m.shape) == m).all(), name
    assert all(len(p) % 2 == 0 and len(p) >= 6 for p in polygons)


def test_an_empty_mask_has_no_polygon_and_a_rectangle_has_four_corners():
    assert mask_polygons(np.zeros((4, 5), dtype=bool)) == []
    m = np.zeros((6, 8), dtype=bool)
    m[1:4, 2:7] = True
    (polygon,) = mask_polygons(m)
    corners = sorted(zip(polygon[0::2], polygon[1::2]))
    assert corners == [(2.0, 1.0), (2.0, 4.0), (7.0, 1.0), (7.0, 4.0)]  # pixel edges, not centres
