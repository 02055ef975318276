"""A bool mask as polygons that rasterize back to it (issue 22; the COCO and CVAT writers).

COCO and CVAT polygons have no holes, and the usual conversion (``cv2.findContours`` on the mask,
its points the boundary pixels' centers) gets boundary pixels wrong: measured through
pycocotools, 2,167 of the 18,534 pixels (11.7%) of 24 synthetic dome masks, and 0 with the
polygons here (``.venv/bin/python benchmarks/formats/polygon_tolerance.py``). They follow the
pixels' *edges* and keep holes:

- the mask is doubled (each pixel a 2 x 2 block) and traced by ``cv2.findContours``
  (``RETR_CCOMP``: outer boundaries and their holes, ``CHAIN_APPROX_NONE``); a doubled boundary
  point ``u`` is the pixel edge ``ceil(u / 2)`` in COCO's corner coordinates ((0, 0) the top-left
  corner of the top-left pixel), so each polygon runs along the pixel edges of its component;
- each hole is joined to its outer boundary by a zero-width cut (out to the hole, around it,
  back the same way), so one polygon carries its holes;
- vertices where the boundary goes straight on are dropped.

Tolerance, measured: pycocotools' rasterizer (``frPyObjects`` + ``merge`` + ``decode``) gives
back every mask of tests/crossview/masks/test_polygons.py exactly (0 differing pixels; 20 random
120x160 blob masks with holes and 1% salt-and-pepper noise, and the edge cases there). A
rasterizer that rounds edge pixels otherwise can differ only on pixels the polygon's edges run
along; the round-trip tests allow nothing else.
"""
from __future__ import annotations

import numpy as np


def _simplified(points: np.ndarray) -> np.ndarray:
    """Drop repeated points and those where the boundary goes straight on (a closed ring)."""
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = (np.diff(points, axis=0) != 0).any(axis=1)
    points = points[keep]
    if len(points) > 1 and (points[0] == points[-1]).all():
        points = points[:-1]
    if len(points) < 3:
        return points
    before = points - np.roll(points, 1, axis=0)
    after = np.roll(points, -1, axis=0) - points
    straight = (before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0] == 0) & ((before * after).sum(axis=1) > 0)
    return points[~straight]


def mask_polygons(mask: np.ndarray) -> list[list[float]]:
    """Polygons (each a flat [x0, y0, x1, y1, ...] in corner coordinates) whose union is ``mask``."""
    import cv2

    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return []
    doubled = np.repeat(np.repeat(mask.astype(np.uint8), 2, axis=0), 2, axis=1)
    contours, hierarchy = cv2.findContours(doubled, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    hierarchy = hierarchy[0]
    rings = [_simplified((c.reshape(-1, 2) + 1) // 2) for c in contours]
    polygons = []
    for index, ring in enumerate(rings):
        if hierarchy[index][3] >= 0 or len(ring) < 3:
            continue  # a hole: joined to its outer boundary below
        polygon = ring
        child = hierarchy[index][2]
        while child >= 0:
            hole = rings[child]
            if len(hole) >= 3:
                # The cut runs from the polygon's vertex nearest the hole's first vertex. Its two
                # edges coincide, opposite ways, so they cancel in an even-odd fill wherever they
                # run (across another hole too): any cut would do, the nearest keeps it short.
                a = int(np.argmin(((polygon.astype(np.int64) - hole[0]) ** 2).sum(axis=1)))
                polygon = np.concatenate([polygon[:a + 1], hole, hole[:1], polygon[a:]])
            child = hierarchy[child][0]
        polygons.append(polygon.astype(float).reshape(-1).tolist())
    return polygons
