"""Masks of a rig of several classes (issue 25; crossview/masks/class_ids.py): COCO categories,
CVAT labels, Label Studio labels and palette/gray PNG label maps become the rig's class ids by
name; a category that is neither a class nor void is refused naming it unless mapped; the later
shape wins where classes overlap and the dry run counts those pixels; ``crossview import``
writes class maps and the rig.json's classes. One-class rigs: test_masks.py, unchanged."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from crossview.cli import main
from crossview.errors import MaskFormatError
from crossview.formats.rig_folder import RigFolder
from crossview.masks.class_ids import VOID_ID, category_ids, parse_class_map, render_classes
from crossview.masks.coco import read_coco
from crossview.masks.cvat import read_cvat
from crossview.masks.labelstudio import read_labelstudio
from crossview.masks.mapping import MASK, check_class_options, described, plan_export
from crossview.masks.png import decode_mask, read_labelmap
from crossview.masks.types import LabeledImage, Shape
from tests.crossview.masks.shapes import rendered
from tests.crossview.masks.test_cvat import TASK
from tests.crossview.masks.test_labelstudio import EXPORT, H, W, monkey_mask
from tests.support.mask_exports import coco_bytes, cvat_coco, expected_monkey, palette_png, rectangle

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # pycocotools under numpy 2
LIMITS = {"max_pixels": 10**7, "max_parse_bytes": 1 << 30}
CLASSES = ("monkey", "person")


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from crossview.synth import make_scene

    root = tmp_path_factory.mktemp("scene")
    make_scene("dome", cameras=4, frames=2, size=(64, 48), seed=0).write(root / "rig")
    folder = RigFolder.open(root / "rig")
    return root, folder, {c: folder.read_mask(c, 0) for c in folder.rig.names}


def _coco(masks):
    return read_coco(coco_bytes(cvat_coco(masks)), "a.json", **LIMITS)


def _person_box(shape, box=(1, 1, 6, 5)):
    return rendered(LabeledImage("x", *shape, (Shape("person", "polygon", rectangle(*box)),), True), "person")


def _overlapping(masks, box):
    """cvat_coco's export with the person box moved to ``box`` (over the first camera's monkey)."""
    doc = cvat_coco(masks)
    for annotation in doc["annotations"]:
        if annotation["category_id"] == 2:
            annotation["segmentation"] = [rectangle(*box)]
    return doc


# ------------------------------------------------------------------------------ categories by name
def test_coco_categories_become_class_ids_by_name_and_the_later_shape_wins(scene):
    _, _, masks = scene
    images = _coco(masks)
    ids = category_ids(images, CLASSES, {}, "a.json")
    assert ids == {"monkey": 1, "person": 2, "void": VOID_ID}
    expected = expected_monkey(masks)
    for k, camera in enumerate(masks):
        view = render_classes(images[2 * k], ids)
        monkey = expected[camera]
        want = monkey.astype(np.uint8)
        overlapped = 0
        if k % 3 == 0:  # the person box is drawn after the monkey: it wins where they overlap
            box = _person_box(monkey.shape)
            want[box] = 2
            overlapped = int((box & monkey).sum())
        assert np.array_equal(view.labels, want), camera
        assert np.array_equal(view.subject, want > 0)
        assert view.overlaps == overlapped
        if k % 3 == 1:  # the void band: ignored pixels, never a class
            assert view.ignore[:, 20:24].all() and not view.labels[:, 20:24].any()
    assert render_classes(images[1], ids) is None  # unannotated: unlabeled, never an empty class map


def test_the_drawing_order_decides_an_overlap_and_is_counted():
    square = Shape("monkey", "polygon", rectangle(0, 0, 6, 6))
    bar = Shape("person", "polygon", rectangle(4, 0, 8, 6))
    ids = {"monkey": 1, "person": 2}
    first = render_classes(LabeledImage("x", 6, 8, (square, bar), True), ids)
    second = render_classes(LabeledImage("x", 6, 8, (bar, square), True), ids)
    assert (first.labels[:, 4:6] == 2).all() and (second.labels[:, 4:6] == 1).all()
    assert first.overlaps == second.overlaps == 12
    same = render_classes(LabeledImage("x", 6, 8, (square, square), True), ids)
    assert same.overlaps == 0  # a class over itself is no overlap


def test_a_category_that_is_no_class_is_refused_naming_it_unless_mapped(scene):
    _, _, masks = scene
    images = _coco(masks)
    with pytest.raises(MaskFormatError, match=r"a.json: category 'person' is not a class of the rig \(classes: "
                                              r"monkey\); map it with class_map, e\.g\. person=monkey"):
        category_ids(images, ("monkey",), {}, "a.json")
    assert category_ids(images, ("monkey",), {"person": "monkey"}, "a.json")["person"] == 1
    assert category_ids(images, ("monkey",), {"person": "void"}, "a.json")["person"] == VOID_ID
    with pytest.raises(MaskFormatError, match=r"person=cat: 'cat' is not a class of the rig"):
        category_ids(images, ("monkey",), {"person": "cat"}, "a.json")


def test_a_category_declared_and_never_drawn_loses_nothing_and_is_not_refused():
    image = LabeledImage("x", 4, 4, (Shape("monkey", "polygon", rectangle(0, 0, 2, 2)),), True,
                         categories=("monkey", "unused label"))
    assert category_ids([image], ("monkey",), {}, "a.json") == {"monkey": 1}


@pytest.mark.parametrize("items, problem", [
    (["cat"], "expected category=class"),
    (["=monkey"], "expected category=class"),
    (["cat=a", "cat=b"], "mapped twice"),
    (["x" * 300 + "=a"], "at most 256"),
    ([",".join(f"c{i}=a" for i in range(70))], "more than 64"),
])
def test_class_map_items_are_bounded_and_named(items, problem):
    with pytest.raises(ValueError, match=problem):
        parse_class_map(items, "--class-map")


def test_parsed_class_maps_and_options_that_do_not_fit_the_rig():
    assert parse_class_map(["cage bar=person, cat = monkey"]) == {"cage bar": "person", "cat": "monkey"}
    with pytest.raises(MaskFormatError, match="category: 'monkey': a rig of classes"):
        check_class_options(CLASSES, "monkey", {})
    with pytest.raises(MaskFormatError, match="class_map: the rig has one class"):
        check_class_options((), None, {"a": "b"})
    with pytest.raises(MaskFormatError, match="'dog' is not a class of the rig"):
        check_class_options(CLASSES, None, {"cat": "dog"})


def test_cvat_labels_map_by_name_and_class_map():
    images = read_cvat(TASK, "annotations.xml", max_pixels=10_000, max_parse_bytes=1 << 20)
    with pytest.raises(MaskFormatError, match="category 'cage bar' is not a class"):
        plan_export(images, "annotations.xml", "cvat", classes=("monkey", "bar"))
    plans = plan_export(images, "annotations.xml", "cvat", classes=("monkey", "bar"), class_map={"cage bar": "bar"},
                        prefix="cam00")
    view = plans[0].decode()
    assert np.array_equal(view.labels == 1, rendered(images[0], "monkey"))
    assert np.array_equal(view.labels == 2, rendered(images[0], "cage bar"))


def test_label_studio_labels_map_by_name():
    images = read_labelstudio(json.dumps(EXPORT).encode(), "export.json", max_pixels=10_000,
                              max_parse_bytes=1 << 22)
    ids = category_ids(images, ("monkey", "bar"), {"cage bar": "bar"}, "export.json")
    view = render_classes(images[0], ids)
    square = rendered(images[0], "cage bar")
    want = monkey_mask().astype(np.uint8)
    want[square] = 2  # the polygon is the later result
    assert view.labels.shape == (H, W) and np.array_equal(view.labels, want)
    assert view.overlaps == int((square & monkey_mask()).sum()) > 0


def test_the_dry_run_of_a_class_rig_counts_pixels_per_class_and_overlaps(scene):
    _, _, masks = scene
    images = _coco(masks)
    plans = described(plan_export(images, "a.json", "coco", classes=CLASSES, strict=False), CLASSES)
    first = next(p for p in plans if p.verdict == MASK)
    report = first.report()
    monkey = expected_monkey(masks)[next(iter(masks))]
    box = _person_box(monkey.shape)
    assert report["class_pixels"] == {"monkey": int((monkey & ~box).sum()), "person": int(box.sum())}
    assert report["overlaps"] == int((monkey & box).sum())
    one_class = plan_export(images, "a.json", "coco", category="monkey", strict=False)
    assert "class_pixels" not in next(p for p in one_class if p.verdict == MASK).report()  # as before classes


# ------------------------------------------------------------------------------ mask images
def test_palette_and_gray_pngs_hold_class_ids_and_255_is_void_in_a_palette():
    indices = np.zeros((8, 10), np.uint8)
    indices[1:4, 1:4] = 1
    indices[4:7, 5:9] = 2
    indices[0, :] = 255
    view = decode_mask(palette_png(indices), "m.png", classes=CLASSES)
    assert np.array_equal(view.labels, np.where(indices == 255, 0, indices))
    assert np.array_equal(view.ignore, indices == 255)
    ok, gray = cv2.imencode(".png", np.where(indices == 255, 0, indices).astype(np.uint8))
    gray_view = decode_mask(gray.tobytes(), "g.png", classes=CLASSES)
    assert np.array_equal(gray_view.labels, view.labels) and gray_view.ignore is None
    indices[2, 2] = 3
    with pytest.raises(MaskFormatError, match=r"m.png: value 3 is not a class id \(0 background, 1..2: monkey, "
                                              r"person; 255 void\)"):
        decode_mask(palette_png(indices), "m.png", classes=CLASSES)


def test_a_binary_mask_or_a_jpeg_does_not_say_which_class_and_is_refused():
    binary = np.zeros((8, 10), np.uint8)
    binary[2:5, 2:5] = 255
    ok, png = cv2.imencode(".png", binary)
    with pytest.raises(MaskFormatError, match="b.png: value 255 is not a class id.*does not say which class"):
        decode_mask(png.tobytes(), "b.png", classes=CLASSES)
    ok, jpeg = cv2.imencode(".jpg", binary)
    with pytest.raises(MaskFormatError, match="b.jpg: a JPEG mask in a rig of classes"):
        decode_mask(jpeg.tobytes(), "b.jpg", classes=CLASSES)
    ok, color = cv2.imencode(".png", np.dstack([binary] * 3))
    with pytest.raises(MaskFormatError, match="needs a labelmap.txt"):
        decode_mask(color.tobytes(), "c.png", classes=CLASSES)


def test_a_label_map_names_its_indices_and_colors_by_class():
    labels = read_labelmap("# label:color_rgb:parts:actions\nbackground:0,0,0::\nperson:10,20,30::\n"
                           "monkey:200,0,0::\nvoid:255,255,255::\ncage:1,2,3::\n", "labelmap.txt")
    indices = np.zeros((6, 6), np.uint8)
    indices[0:2] = 1  # person, the label map's first class: the rig's second
    indices[2:4] = 2
    indices[5] = 3
    view = decode_mask(palette_png(indices), "m.png", labels=labels, classes=CLASSES)
    assert (view.labels[0:2] == 2).all() and (view.labels[2:4] == 1).all() and view.ignore[5].all()
    indices[4, 0] = 4  # cage: a label, not a class of the rig, and now a pixel has it
    with pytest.raises(MaskFormatError, match="category 'cage' is not a class of the rig"):
        decode_mask(palette_png(indices), "m.png", labels=labels, classes=CLASSES)
    mapped = decode_mask(palette_png(indices), "m.png", labels=labels, classes=CLASSES, class_map={"cage": "monkey"})
    assert mapped.labels[4, 0] == 1
    rgb = np.zeros((6, 6, 3), np.uint8)
    rgb[0:2] = (10, 20, 30)
    rgb[2:4] = (200, 0, 0)
    rgb[5] = (255, 255, 255)
    ok, png = cv2.imencode(".png", rgb[:, :, ::-1])
    color = decode_mask(png.tobytes(), "c.png", labels=labels, classes=CLASSES)
    assert np.array_equal(color.labels, view.labels) and np.array_equal(color.ignore, view.ignore)
    rgb[3, 3] = (7, 7, 7)
    ok, png = cv2.imencode(".png", rgb[:, :, ::-1])
    with pytest.raises(MaskFormatError, match=r"color \(7, 7, 7\) at \(3, 3\) is no label's color"):
        decode_mask(png.tobytes(), "c.png", labels=labels, classes=CLASSES)


# ------------------------------------------------------------------------------ crossview import
def _import(root, out, masks, *extra):
    return main(["import", str(root / "rig" / "rig.json"), "--images", str(root / "rig" / "images"),
                 "--masks", str(masks), "--out", str(out), *extra])


def _coco_folder(tmp_path, masks, doc=None):
    folder = tmp_path / "export"
    folder.mkdir()
    (folder / "instances_default.json").write_bytes(coco_bytes(doc or cvat_coco(masks)))
    return folder


def test_import_writes_class_maps_and_the_classes(scene, tmp_path):
    root, _, masks = scene
    export = _coco_folder(tmp_path, masks)
    assert _import(root, tmp_path / "out", export, "--classes", "monkey,person") == 0
    folder = RigFolder.open(tmp_path / "out")
    assert folder.rig.classes == CLASSES
    assert json.loads((tmp_path / "out" / "rig.json").read_text())["classes"] == list(CLASSES)
    images = _coco(masks)
    ids = category_ids(images, CLASSES, {}, "a.json")
    for k, camera in enumerate(masks):
        want = render_classes(images[2 * k], ids)
        assert np.array_equal(folder.read_class_map(camera, 0), want.labels), camera
        assert folder.read_class_map(camera, 1) is None  # unlabeled stays unlabeled
        if want.ignore is not None:
            assert np.array_equal(folder.read_ignore(camera, 0), want.ignore)


def test_import_refuses_what_does_not_fit_the_classes_and_writes_nothing(scene, tmp_path, capsys):
    root, _, masks = scene
    export = _coco_folder(tmp_path, masks)
    assert _import(root, tmp_path / "a", export, "--classes", "monkey") != 0
    assert "category 'person' is not a class of the rig" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
    assert _import(root, tmp_path / "b", export, "--classes", "monkey", "--class-map", "person=void") == 0
    assert RigFolder.open(tmp_path / "b").rig.classes == ("monkey",)
    for bad, said in [(["--classes", "monkey,void"], "reserved"), (["--class-map", "person"], "category=class"),
                      (["--classes", "monkey,person", "--category", "monkey"], "a rig of classes")]:
        assert _import(root, tmp_path / "c", export, *bad) != 0
        assert said in capsys.readouterr().err
        assert not (tmp_path / "c").exists()


def test_import_dry_run_lists_class_pixels_and_overlaps(scene, tmp_path, capsys):
    root, _, masks = scene
    first = next(iter(masks))
    monkey = expected_monkey(masks)[first]
    ys, xs = np.nonzero(monkey)
    where = (float(xs.mean()) - 3, float(ys.mean()) - 3, float(xs.mean()) + 3, float(ys.mean()) + 3)
    export = _coco_folder(tmp_path, masks, _overlapping(masks, where))
    capsys.readouterr()
    assert _import(root, tmp_path / "out", export, "--classes", "monkey,person", "--dry-run") == 0
    out = capsys.readouterr().out
    box = _person_box(monkey.shape, where)
    assert (monkey & box).sum() > 0
    assert (f"-> {first}/0 [monkey {int((monkey & ~box).sum())} px, person {int(box.sum())} px; "
            f"{int((monkey & box).sum())} px overlapped by a later shape]") in out
    assert not (tmp_path / "out").exists()
