"""Does datumaro read crossview's CVAT XML as crossview does? (issue 22; docs/labeling.md).

datumaro (the maintained reader of CVAT XML) is not a test dependency: installed into the
project's venv it would downgrade opencv-python-headless and pillow. So this runs in two venvs:

    .venv/bin/python benchmarks/formats/cvat_datumaro.py write /tmp/dmcheck
    python -m venv /tmp/dmvenv && /tmp/dmvenv/bin/pip install datumaro pycocotools
    /tmp/dmvenv/bin/python benchmarks/formats/cvat_datumaro.py check /tmp/dmcheck

``write`` (crossview's venv) writes two CVAT folders, ``task/`` (tests/crossview/masks/test_cvat.py's
task export: polygons, CVAT masks, boxes, unannotated frames, two labels) and ``written/``
(``write_cvat`` of random masks), with empty image files (datumaro looks for them) and
crossview's masks per (image, label) in ``ours.npz``; ``check`` (datumaro's venv) imports both
with datumaro's ``cvat`` importer, fills polygons with pycocotools, and prints how many masks
differ from crossview's.
"""
from __future__ import annotations

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CATEGORIES = ("monkey", "cage bar")


def write(root: Path) -> None:
    sys.path.insert(0, str(REPO))
    import numpy as np

    from crossview.masks.cvat import read_cvat, write_cvat
    from tests.crossview.masks.shapes import rendered
    from tests.crossview.masks.test_cvat import TASK

    rng = np.random.default_rng(3)
    views = [(f"w{k}.png", rng.random((30, 40)) < 0.3) for k in range(3)]
    ours = {}
    for folder, data in (("task", TASK), ("written", write_cvat(views, "monkey"))):
        (root / folder / "images").mkdir(parents=True, exist_ok=True)
        (root / folder / "annotations.xml").write_bytes(data)
        for image in read_cvat(data, folder, max_pixels=1 << 20, max_parse_bytes=1 << 22):
            (root / folder / "images" / image.source).touch()
            for category in CATEGORIES:
                ours[f"{folder}|{Path(image.source).stem}|{category}"] = rendered(image, category)
    np.savez(root / "ours.npz", **ours)
    print(f"wrote {root}")


def check(root: Path) -> None:
    import datumaro as dm
    import numpy as np
    from pycocotools import mask as coco_mask

    ours = np.load(root / "ours.npz")
    checked = differ = 0
    for folder in ("task", "written"):
        dataset = dm.Dataset.import_from(str(root / folder), "cvat")
        labels = dataset.categories()[dm.AnnotationType.label]
        for item in dataset:
            for category in CATEGORIES:
                key = f"{folder}|{item.id}|{category}"
                if key not in ours:
                    continue
                mine = ours[key]
                theirs = np.zeros(mine.shape, bool)
                for ann in item.annotations:
                    if labels[ann.label].name != category:
                        continue
                    if ann.type == dm.AnnotationType.mask:
                        theirs |= ann.image.astype(bool)
                    elif ann.type == dm.AnnotationType.polygon:
                        rle = coco_mask.frPyObjects([list(ann.points)], *mine.shape)
                        theirs |= coco_mask.decode(coco_mask.merge(rle)).astype(bool)
                checked += 1
                if (theirs != mine).any():
                    differ += 1
                    print(f"differs: {key}: {int((theirs != mine).sum())} pixels")
    print(f"datumaro {dm.__version__}: {checked} masks checked, {differ} differ")


if __name__ == "__main__":
    {"write": write, "check": check}[sys.argv[1]](Path(sys.argv[2]))
