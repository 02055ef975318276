"""Predictions back out (crossview/masks/export.py, coco_write.py): every format written from a
predictions folder reads back to the same masks: COCO RLE through pycocotools bit for bit, COCO
polygons within crossview/masks/polygons.py's tolerance (0 pixels here), CVAT masks and Label
Studio brushes through crossview's readers bit for bit."""
from __future__ import annotations

import io
import json
import zipfile

import cv2
import numpy as np
import pytest
from pycocotools import mask as coco_mask

from crossview.masks.cvat import read_cvat
from crossview.masks.export import (FORMATS, check_pattern, decode_png, export_bytes, folder_views, view_name,
                                    zip_views)
from crossview.masks.labelstudio import read_labelstudio
from tests.crossview.masks.shapes import rendered

LIMITS = dict(max_pixels=1 << 20, max_parse_bytes=1 << 24)


def predicted(rng, cameras=("cam00", "cam01"), frames=(0, 7, 12), shape=(24, 32)) -> dict:
    views = {}
    for camera in cameras:
        for frame in frames:
            m = np.zeros(shape, bool)
            cv2.circle(m.view(np.uint8), (int(rng.integers(8, 24)), int(rng.integers(8, 16))), 7, 1, -1)
            m[rng.random(shape) < 0.02] ^= True
            m[11:13, 15:17] = False  # often a hole
            views[camera, frame] = m
    views["cam01", 12] = np.zeros(shape, bool)  # the model saw nothing there
    return views


def predictions_folder(tmp_path, views):
    for (camera, frame), mask in views.items():
        path = tmp_path / "masks" / camera / f"{frame:06d}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), mask.astype(np.uint8) * 255)
    return tmp_path


def coco_masks(data: bytes) -> dict[str, np.ndarray | None]:
    coco = json.loads(data)
    out = {image["file_name"]: None for image in coco["images"]}
    by_id = {image["id"]: image for image in coco["images"]}
    for ann in coco["annotations"]:
        image = by_id[ann["image_id"]]
        seg = ann["segmentation"]
        if isinstance(seg, list):
            seg = coco_mask.merge(coco_mask.frPyObjects(seg, image["height"], image["width"]))
        else:
            seg = {"size": seg["size"], "counts": seg["counts"].encode()}
        out[image["file_name"]] = coco_mask.decode(seg).astype(bool)
    return out


@pytest.mark.parametrize("fmt", [f for f in FORMATS if f != "png"])
def test_every_format_reads_back_to_the_predicted_masks(tmp_path, fmt):
    views = predicted(np.random.default_rng(7))
    folder = predictions_folder(tmp_path, views)
    pattern = "{camera}/frame_{frame}.PNG"
    data = export_bytes(folder_views(folder, 1 << 20), fmt, category="monkey", pattern=pattern)
    names = {view_name(pattern, c, f): views[c, f] for c, f in views}
    assert len(names) == len(views) and "cam01/frame_000012.PNG" in names
    if fmt.startswith("coco"):
        got = coco_masks(data)
        assert json.loads(data)["categories"] == [{"id": 1, "name": "monkey", "supercategory": ""}]
        assert set(got) == set(names)  # every predicted view is an image
        for name, mask in names.items():
            assert (got[name] is None) is (not mask.any())  # an empty prediction has no annotation
            if mask.any():
                assert (got[name] == mask).all(), name  # RLE bit for bit; polygons: 0 pixels off
        return
    reader = read_cvat if fmt == "cvat" else read_labelstudio
    images = reader(data, f"export.{fmt}", **LIMITS)
    assert [i.source for i in images] == sorted(names)
    for image in images:
        mask = names[image.source]
        assert image.annotated is bool(mask.any())
        if mask.any():
            assert (rendered(image, "monkey") == mask).all(), image.source


def test_coco_rle_is_pycocotools_own_encoding():
    views = predicted(np.random.default_rng(8))
    data = export_bytes(((c, f, m) for (c, f), m in sorted(views.items())), "coco-rle")
    coco = json.loads(data)
    assert coco["categories"][0]["name"] == "subject"
    for ann in coco["annotations"]:
        image = coco["images"][ann["image_id"] - 1]
        camera, stem = image["file_name"].split("/")
        mask = views[camera, int(stem[:-4])]
        theirs = coco_mask.encode(np.asfortranarray(mask.astype(np.uint8)))
        assert ann["segmentation"] == {"size": theirs["size"], "counts": theirs["counts"].decode()}
        assert ann["area"] == int(coco_mask.area(theirs)) and ann["bbox"] == coco_mask.toBbox(theirs).tolist()


def test_png_zip_holds_each_mask_by_its_name(tmp_path):
    views = predicted(np.random.default_rng(9))
    data = export_bytes(folder_views(predictions_folder(tmp_path, views), 1 << 20), "png",
                        pattern="{camera}_{frame:d}.jpg")
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        assert sorted(archive.namelist()) == sorted(f"masks/{c}_{f}.png" for c, f in views)
        assert (decode_png(archive.read("masks/cam00_7.png"), "x", 1 << 20) == views["cam00", 7]).all()
        # and the zip of a run (masks/<camera>/<frame>.png) is read back as views
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for (c, f), m in views.items():
            archive.writestr(f"masks/{c}/{f:06d}.png", cv2.imencode(".png", m.astype(np.uint8) * 255)[1].tobytes())
        archive.writestr("predictions.json", "{}")
    with zipfile.ZipFile(buffer) as archive:
        got = {(c, f): m for c, f, m in zip_views(archive, 1 << 20)}
    assert got.keys() == views.keys() and all((got[k] == views[k]).all() for k in views)


@pytest.mark.parametrize("pattern, message", [
    ("{camera}.png", "name pattern: '{camera}.png': expected {camera} and {frame} once each"),
    ("{camera}/{frame}/{frame}.png", "expected {camera} and {frame} once each"),
    ("{camera}/{user}.png", "only {camera} and {frame} (or {frame:04d}) are known, got {user}"),
    ("{camera!r}/{frame}.png", "got {camera!r}"),
    ("{camera}/{frame:x}.png", "{frame:x}: expected an integer spec"),
    ("../{camera}/{frame}.png", "a name, not a path out of its folder"),
    ("/{camera}/{frame}.png", "a name, not a path out of its folder"),
    ("{camera}/{frame.real}.png", "got {frame.real}"),
    ("{camera}/{frame", "name pattern: '{camera}/{frame': "),
    ("x" * 201, "name pattern: expected 1 to 200 printable characters"),
])
def test_a_bad_name_pattern_is_refused_naming_it(pattern, message):
    with pytest.raises(ValueError) as caught:
        check_pattern(pattern)
    assert message in str(caught.value), str(caught.value)


def test_names_the_pattern_makes():
    assert view_name("{camera}/{frame}.png", "cam00", 12) == "cam00/000012.png"
    assert view_name("task 3/{camera}/frame_{frame:04d}.PNG", "c1", 12) == "task 3/c1/frame_0012.PNG"
    assert view_name("{camera}-{frame:d}.jpg", "c1", 12) == "c1-12.jpg"
    with pytest.raises(ValueError, match="names cam00 frame 1 and cam00 frame 1 alike|alike"):
        export_bytes([("cam00", 1, np.ones((2, 2), bool)), ("cam00", 1, np.ones((2, 2), bool))], "cvat")
    with pytest.raises(ValueError, match=r"^format: 'tiff' is not one of png, coco-rle"):
        export_bytes([], "tiff")


def test_a_png_larger_than_the_limit_is_refused_before_decoding():
    big = cv2.imencode(".png", np.zeros((2000, 3000), np.uint8))[1].tobytes()
    with pytest.raises(ValueError, match=r"^m.png: 3000x2000 is 6000000 pixels, at most 1000000$"):
        decode_png(big, "m.png", 1_000_000)
    with pytest.raises(ValueError, match="^m.png: not a PNG$"):
        decode_png(b"GIF89a" + bytes(30), "m.png", 1_000_000)
