"""Class-map predictions back out (issue 25; crossview/masks/export.py): every format holds one
category per class, named as the class, and reads back through crossview's own readers (a rig of
those classes) to the same class maps; ``png`` is palette PNGs with the labelmap.txt that names
their indices; the classes come from the predictions' classes.json or --classes, and a value
that is no class is refused naming the file. One class: tests/crossview/masks/test_export.py."""
from __future__ import annotations

import io
import json
import zipfile

import cv2
import numpy as np
import pytest

from crossview.cli import main
from crossview.masks.cvat import read_cvat
from crossview.masks.coco import read_coco
from crossview.masks.export import (CLASSES_FILE, FORMATS, export_bytes, folder_views, read_classes, view_name,
                                    zip_views)
from crossview.masks.labelstudio import read_labelstudio
from crossview.masks.mapping import MASK, UNLABELED, plan_export
from crossview.masks.png import decode_mask, read_labelmap

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # pycocotools under numpy 2
LIMITS = dict(max_pixels=1 << 20, max_parse_bytes=1 << 24)
CLASSES = ("monkey-a", "monkey-b", "ball")
READERS = {"coco-rle": read_coco, "coco-polygons": read_coco, "cvat": read_cvat, "labelstudio": read_labelstudio}


def predicted(rng, shape=(24, 32)) -> dict:
    """Class maps of two cameras x three frames: overlapping discs (the later class on top), a
    view of class 3 only, and a view predicted empty."""
    views = {}
    for camera in ("cam00", "cam01"):
        for frame in (0, 7, 12):
            labels = np.zeros(shape, np.uint8)
            for k in (1, 2, 3):
                cv2.circle(labels, (int(rng.integers(6, 26)), int(rng.integers(6, 18))), int(rng.integers(3, 7)), k, -1)
            labels[rng.random(shape) < 0.01] = 0
            views[camera, frame] = labels
    views["cam01", 7] = np.where(views["cam01", 7] == 3, 3, 0).astype(np.uint8)
    views["cam01", 12] = np.zeros(shape, np.uint8)
    return views


def predictions_folder(root, views, classes=CLASSES):
    for (camera, frame), labels in views.items():
        path = root / "masks" / camera / f"{frame:06d}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), labels)
    (root / CLASSES_FILE).write_text(json.dumps(list(classes)))
    return root


@pytest.mark.parametrize("fmt", [f for f in FORMATS if f != "png"])
def test_every_format_holds_a_category_per_class_and_reads_back_to_the_class_maps(tmp_path, fmt):
    views = predicted(np.random.default_rng(3))
    folder = predictions_folder(tmp_path, views)
    classes = read_classes(folder)
    assert classes == CLASSES
    pattern = "{camera}/frame_{frame}.PNG"
    data = export_bytes(folder_views(folder, 1 << 20, classes), fmt, pattern=pattern, classes=classes)
    if fmt.startswith("coco"):
        assert json.loads(data)["categories"] == [{"id": k + 1, "name": n, "supercategory": ""}
                                                  for k, n in enumerate(CLASSES)]
    images = READERS[fmt](data, f"export.{fmt}", **LIMITS)
    plans = plan_export(images, "export", fmt, classes=CLASSES, pattern=None, strict=False)
    by_name = {view_name(pattern, c, f): labels for (c, f), labels in views.items()}
    assert sorted(i.source for i in images) == sorted(by_name)
    for image, plan in zip(images, plans):
        labels = by_name[image.source]
        if not labels.any():
            assert plan.verdict == UNLABELED  # a prediction of nothing never becomes a label
            continue
        assert plan.verdict == MASK
        np.testing.assert_array_equal(plan.decode().labels, labels, err_msg=image.source)


def test_png_is_palette_pngs_whose_labelmap_names_each_class(tmp_path):
    views = predicted(np.random.default_rng(4))
    folder = predictions_folder(tmp_path, views)
    data = export_bytes(folder_views(folder, 1 << 20, CLASSES), "png", classes=CLASSES)
    archive = zipfile.ZipFile(io.BytesIO(data))
    labels = read_labelmap(archive.read("masks/labelmap.txt").decode(), "labelmap.txt")
    assert [label.name for label in labels] == ["background", *CLASSES]
    for (camera, frame), want in views.items():
        png = archive.read(f"masks/{camera}/{frame:06d}.png")
        assert png[25] == 3  # IHDR colour type 3: a palette PNG, each class in its colour
        # Read back by name, into a rig whose classes are in another order.
        view = decode_mask(png, camera, labels=labels, classes=("ball", "monkey-b", "monkey-a"))
        np.testing.assert_array_equal(view.labels, np.choose(want, [0, 3, 2, 1]).astype(np.uint8))


def test_a_value_that_is_no_class_is_refused_naming_the_file(tmp_path):
    views = predicted(np.random.default_rng(5))
    folder = predictions_folder(tmp_path, views, classes=("monkey-a", "monkey-b"))
    with pytest.raises(ValueError, match=r"cam00/000000.png: value 3 is not a class id \(0 background, 1..2"):
        list(folder_views(folder, 1 << 20, read_classes(folder)))


def test_a_zip_names_its_classes_and_a_bad_classes_file_is_refused(tmp_path):
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as archive:
        archive.writestr(CLASSES_FILE, json.dumps(["a", "b"]))
        ok, png = cv2.imencode(".png", np.array([[0, 1], [2, 0]], np.uint8))
        archive.writestr("masks/cam00/000000.png", png.tobytes())
    archive = zipfile.ZipFile(io.BytesIO(out.getvalue()))
    assert read_classes(archive) == ("a", "b")
    [(camera, frame, labels)] = list(zip_views(archive, 100, classes=("a", "b")))
    assert labels.tolist() == [[0, 1], [2, 0]]
    (tmp_path / CLASSES_FILE).write_text(json.dumps(["a", "void"]))
    with pytest.raises(ValueError, match=r"classes\[1\].*reserved"):
        read_classes(tmp_path)
    (tmp_path / CLASSES_FILE).write_text("[" + '"a",' * 2000 + '"b"]')
    with pytest.raises(ValueError, match="at most 4096"):
        read_classes(tmp_path)


def test_crossview_export_of_class_predictions(tmp_path, capsys):
    views = predicted(np.random.default_rng(6))
    folder = predictions_folder(tmp_path / "p", views)
    out = tmp_path / "out.json"
    assert main(["export", str(folder), "--format", "coco-rle", "--out", str(out), "--json"]) == 0
    assert [c["name"] for c in json.loads(out.read_text())["categories"]] == list(CLASSES)
    capsys.readouterr()
    assert main(["export", str(folder), "--format", "cvat", "--out", str(tmp_path / "x.xml"),
                 "--classes", "monkey-a,void"]) != 0
    assert "reserved" in capsys.readouterr().err and not (tmp_path / "x.xml").exists()
