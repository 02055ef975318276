"""How many pixels a mask loses as COCO / CVAT polygons and back (issue 22; crossview/masks/polygons.py).

Masks: the 24 views of ``make_scene(rig="dome", cameras=6, frames=4, size=(160, 120), seed=5)``
(a synthetic subject, no holes) and 20 random 120x160 blob masks with a hole and 1% salt and
pepper noise (tests/crossview/masks/test_polygons.py's). Each is made polygons two ways, then
filled back by pycocotools (``frPyObjects`` + ``merge`` + ``decode``), and the pixels that
differ from the mask are counted, as a share of the masks' pixels:

- ``centre line``: ``cv2.findContours(..., RETR_EXTERNAL, CHAIN_APPROX_SIMPLE)``, its points the
  boundary pixels' centres (+0.5 into corner coordinates), the usual conversion;
- ``pixel edges``: crossview's ``mask_polygons`` (the pixels' edges, holes by zero-width cuts).

    .venv/bin/python benchmarks/formats/polygon_tolerance.py
"""
from __future__ import annotations

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))


def main() -> None:
    import cv2
    import numpy as np
    from pycocotools import mask as coco_mask

    from crossview.masks.polygons import mask_polygons
    from crossview.synth import make_scene
    from tests.crossview.masks.test_polygons import blob

    def filled(polygons, h, w):
        if not polygons:
            return np.zeros((h, w), bool)
        return coco_mask.decode(coco_mask.merge(coco_mask.frPyObjects(polygons, h, w))).astype(bool)

    def centre_line(mask):
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        return [(c.reshape(-1, 2) + 0.5).reshape(-1).tolist() for c in contours if len(c) >= 3]

    scene = make_scene(rig="dome", cameras=6, frames=4, size=(160, 120), seed=5)
    synthetic = [m for f in range(4) for m in scene.render(f)[1]]
    rng = np.random.default_rng(1)
    blobs = [blob(rng) for _ in range(20)]
    print(f"{'masks':>22}  {'pixels':>7}  {'centre line wrong':>17}  {'pixel edges wrong':>17}")
    for name, masks in (("synthetic dome, 24", synthetic), ("blobs with holes, 20", blobs)):
        total = sum(int(m.sum()) for m in masks)
        centre = sum(int((filled(centre_line(m), *m.shape) != m).sum()) for m in masks)
        edges = sum(int((filled(mask_polygons(m), *m.shape) != m).sum()) for m in masks)
        print(f"{name:>22}  {total:>7}  {centre:>8} ({100 * centre / total:4.1f}%)  {edges:>8} ({100 * edges / total:4.1f}%)")


if __name__ == "__main__":
    main()
