"""crossview.masks offline: COCO and palette PNG fixtures written to their documented formats
(tests/support/mask_exports.py) read to exactly the expected views and pixels, by the library and
by ``crossview import --masks``: an unannotated image never becomes a labeled empty mask; two
categories are an error that lists them unless one is named; CVAT's ``frame_N`` names and task
folders map; a void border is never subject; a dry run writes nothing."""
from __future__ import annotations

import json
import time

import cv2
import numpy as np
import pytest

from crossview.cli import main
from crossview.errors import MaskFormatError
from crossview.formats.rig_folder import RigFolder
from crossview.masks import readers
from crossview.masks.coco import read_coco
from crossview.masks.mapping import MASK, UNLABELED, plan_export
from crossview.masks.naming import NamePattern, view_of
from crossview.masks.png import decode_mask, read_labelmap
from crossview.masks.render import choose_category, render
from tests.support.mask_exports import coco_bytes, cvat_coco, expected_monkey, palette_png, voc_indices, void_border

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # pycocotools under numpy 2
LIMITS = {"max_pixels": 10**7, "max_parse_bytes": 1 << 30}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from crossview.synth import make_scene

    root = tmp_path_factory.mktemp("scene")
    make_scene("dome", cameras=4, frames=2, size=(64, 48), seed=0).write(root / "rig")
    folder = RigFolder.open(root / "rig")
    return root, folder, {c: folder.read_mask(c, 0) for c in folder.rig.names}


def _coco_images(masks):
    return read_coco(coco_bytes(cvat_coco(masks)), "a.json", **LIMITS)


# ------------------------------------------------------------------------------ the records
def test_coco_records_keep_categories_and_who_was_annotated(scene):
    _, _, masks = scene
    images = _coco_images(masks)
    assert [(i.source, i.annotated) for i in images][:4] == [("task_7/cam00/frame_000000.PNG", True),
                                                             ("task_7/cam00/frame_000001.PNG", False),
                                                             ("task_7/cam01/frame_000000.PNG", True),
                                                             ("task_7/cam01/frame_000001.PNG", False)]
    assert images[0].categories == ("monkey", "person", "void")
    assert sorted({s.category for s in images[0].shapes}) == ["monkey", "person"]
    assert [s.kind for s in images[2].shapes] == ["polygon", "rle"]


def test_an_unannotated_image_is_unlabeled_never_an_empty_mask(scene):
    _, _, masks = scene
    unannotated = _coco_images(masks)[1]
    assert render(unannotated, "monkey") is None
    empty = render(unannotated, "monkey", empty_means_no_subject=True)
    assert empty.subject.shape == (48, 64) and not empty.subject.any()


def test_two_categories_are_an_error_that_lists_them_unless_one_is_named(scene):
    _, _, masks = scene
    images = _coco_images(masks)
    with pytest.raises(MaskFormatError) as refused:
        choose_category(images, None, "a.json")
    assert str(refused.value) == "a.json: the file has 2 categories ('monkey', 'person'); choose the subject's " \
                                 "with category"
    assert choose_category(images, "person", "a.json") == "person"
    with pytest.raises(MaskFormatError, match=r"a.json: category 'dog' is not one of the file's categories: "
                                              r"'monkey', 'person'"):
        choose_category(images, "dog", "a.json")
    with pytest.raises(MaskFormatError, match="'VOID' is a void category"):
        choose_category(images, "VOID", "a.json")


def test_each_view_is_the_chosen_category_pixel_for_pixel_and_void_is_never_subject(scene):
    _, _, masks = scene
    images = [i for i in _coco_images(masks) if i.annotated]
    expected = expected_monkey(masks)
    for image in images:
        camera = image.source.split("/")[1]
        view = render(image, "monkey")
        np.testing.assert_array_equal(view.subject, expected[camera], err_msg=camera)
        if camera == "cam01":  # the void band is ignored, never subject
            assert view.ignore[:, 20:24].all() and not view.subject[:, 20:24].any()
        else:
            assert view.ignore is None
    person = render(images[0], "person").subject
    assert person.sum() == 5 * 4 and person[1:5, 1:6].all()  # pycocotools' fill of the 5x4 box


def test_an_annotated_image_without_the_chosen_category_is_labeled_with_no_subject(scene):
    _, _, masks = scene
    cam01 = [i for i in _coco_images(masks) if i.annotated][1]
    view = render(cam01, "person")
    assert view is not None and not view.subject.any()


def test_coco_errors_name_the_field():
    doc = {"images": [{"id": 1, "file_name": "cam00/000000.png", "width": 4, "height": 3}],
           "annotations": [{"image_id": 1, "category_id": 1, "segmentation": [[0, 0, 2, 0, 2, 2]]}] * 3
           + [{"image_id": [1], "segmentation": []}], "categories": [{"id": 1, "name": "a"}]}
    with pytest.raises(MaskFormatError, match=r"^f.json: annotations\[3\].image_id: \[1\] is not an id"):
        read_coco(json.dumps(doc).encode(), "f.json", **LIMITS)
    doc["annotations"][3] = {"image_id": 1, "category_id": 9, "segmentation": []}
    with pytest.raises(MaskFormatError, match=r"annotations\[3\].category_id: 9 names no category of the file"):
        read_coco(json.dumps(doc).encode(), "f.json", **LIMITS)
    doc["categories"].append({"id": 2, "name": "a"})
    with pytest.raises(MaskFormatError, match=r"categories\[1\].name: 'a' is the name of categories\[0\] too"):
        read_coco(json.dumps(doc).encode(), "f.json", **LIMITS)


def test_read_export_detects_coco_from_content_and_dispatches_by_the_registry(scene, monkeypatch):
    _, _, masks = scene
    data = coco_bytes(cvat_coco(masks))
    assert readers.detect_format(b"  \n" + data, "x.bin") == "coco"
    assert len(readers.read_export(data, "x.bin", **LIMITS)) == 8
    seen = []
    monkeypatch.setitem(readers.FORMAT_READERS, "cvat", lambda d, what, **limits: seen.append((what, limits)) or [])
    assert readers.read_export(b"<?xml version='1.0'?><annotations/>", "t.xml", **LIMITS) == []
    assert seen == [("t.xml", LIMITS)]
    with pytest.raises(MaskFormatError, match="not a mask export"):
        readers.read_export(b"\x89PNG....", "m.png", **LIMITS)


# ------------------------------------------------------------------------------ names
@pytest.mark.parametrize("name, view", [
    ("cam00/000012.png", ("cam00", 12)),
    ("cam00/frame_000012.PNG", ("cam00", 12)),
    ("cam00/FRAME_12.jpg", ("cam00", 12)),
    ("task_3/cam01/frame_000007.png", ("cam01", 7)),
    ("C:\\export\\cam02\\frame_000001.png", ("cam02", 1)),
])
def test_built_in_layouts_map(name, view):
    assert view_of(name, "images[0]") == view


@pytest.mark.parametrize("name, problem", [
    ("frame_000012.PNG", "is not <camera>/<frame>.<ext>"),
    ("../cam00/frame_1.png", "is not <camera>/<frame>.<ext>"),
    ("cam 00/frame_1.png", "camera 'cam 00' is not a name"),
    ("cam00/frame_x1.png", "frame 'x1' is not a frame name"),
])
def test_names_that_map_to_no_view_are_refused_naming_the_file(name, problem):
    with pytest.raises(MaskFormatError, match=f"^images\\[0\\]: file_name {json.dumps(name)[1:-1]!r}"[:-1]):
        view_of(name, "images[0]")
    with pytest.raises(MaskFormatError, match=problem):
        view_of(name, "images[0]")


def test_a_user_pattern_maps_what_it_says_and_escapes_the_rest():
    pattern = NamePattern.compile("{camera}_view/img.{frame}+.png")
    assert view_of("export/cam03_view/IMG.000042+.PNG", "x", pattern) == ("cam03", 42)
    with pytest.raises(MaskFormatError, match="does not match the name pattern"):
        view_of("export/cam03_view/imgX000042+.png", "x", pattern)  # '.' is a dot, not any character
    flat = NamePattern.compile("{camera}-{frame}.png")
    assert view_of("cam-a-7.png", "x", flat) == ("cam-a", 7)
    with pytest.raises(MaskFormatError, match=r"camera 'a\.\.b' is not a name \(it contains '\.\.'\)"):
        view_of("a..b-7.png", "x", flat)  # what the pattern takes, the names rule still judges


@pytest.mark.parametrize("text, problem", [
    ("frame_{frame}.png", "needs {camera} and {frame}, each once"),
    ("{camera}/{frame}/{frame}.png", "needs {camera} and {frame}, each once"),
    ("{camera}/{frame}{x}.png", "only {camera} and {frame} are placeholders"),
    ("/{camera}/{frame}.png", "not a relative path pattern"),
    ("{camera}/{frame}" + "a" * 200, "a pattern is 1 to 200 characters"),
])
def test_bad_patterns_are_refused(text, problem):
    with pytest.raises(MaskFormatError, match=f"^--name-pattern: .*{problem.replace('{', '.').replace('}', '.')}"):
        NamePattern.compile(text)


def test_a_pattern_stays_fast_on_hostile_names():
    pattern = NamePattern.compile("{camera}{frame}.png")
    name = "a" * 60_000 + "1" * 5_000
    start = time.perf_counter()
    with pytest.raises(MaskFormatError):
        view_of(name, "x", pattern)
    assert time.perf_counter() - start < 0.5


# ------------------------------------------------------------------------------ palette PNGs
def test_a_palette_pngs_void_border_is_ignored_never_subject(scene):
    _, _, masks = scene
    subject = masks["cam03"]
    view = decode_mask(palette_png(voc_indices(subject)), "m.png")
    border = void_border(subject)
    np.testing.assert_array_equal(view.subject, subject & ~border)
    np.testing.assert_array_equal(view.ignore, border)
    # OpenCV alone reads the palette's colours: the void border became subject before issue 22.
    colours = cv2.imdecode(np.frombuffer(palette_png(voc_indices(subject)), np.uint8), cv2.IMREAD_UNCHANGED)
    assert ((colours > 0).any(axis=2) & border).sum() == border.sum()


def test_palette_classes_are_chosen_by_index_or_label_map_name(scene):
    _, _, masks = scene
    one, other = masks["cam00"], np.zeros((48, 64), bool)
    other[2:8, 50:60] = True
    png = palette_png(voc_indices(one & ~other, other))
    with pytest.raises(MaskFormatError, match=r"m.png: the palette PNG holds 2 classes \(indices 1, 2\); choose"):
        decode_mask(png, "m.png")
    assert decode_mask(png, "m.png", category="2").subject.sum() == (other & ~void_border(other)).sum()
    labels = read_labelmap("# label:color_rgb:parts:actions\nbackground:0,0,0::\nmonkey:128,0,0::\n"
                           "banana:0,128,0::\n", "labelmap.txt")
    assert decode_mask(png, "m.png", category="banana", labels=labels).subject.sum() == \
        decode_mask(png, "m.png", category="2").subject.sum()
    with pytest.raises(MaskFormatError, match="the label map has 2 classes \\('monkey', 'banana'\\)"):
        decode_mask(png, "m.png", labels=labels)


def test_gray_and_jpeg_masks_keep_their_rule():
    gray = np.array([[0, 1, 255]], np.uint8)
    assert decode_mask(cv2.imencode(".png", gray)[1].tobytes(), "g.png").subject.tolist() == [[False, True, True]]
    jpeg = cv2.imencode(".jpg", np.full((8, 8), 120, np.uint8))[1].tobytes()
    assert not decode_mask(jpeg, "g.jpg").subject.any()  # 120 is below mid-grey


# ------------------------------------------------------------------------------ the upload plan
def test_the_plan_lists_each_image_and_skips_what_maps_to_nothing(scene):
    _, _, masks = scene
    doc = cvat_coco(masks)
    doc["images"][0]["file_name"] = "frame_000000.PNG"  # no camera folder
    images = read_coco(coco_bytes(doc), "a.json", **LIMITS)
    plans = plan_export(images, "a.json", "coco", category="monkey", strict=False)
    assert [(p.verdict, p.camera, p.frame) for p in plans[:3]] == [("skipped", None, None), (UNLABELED, None, None),
                                                                  (MASK, "cam01", 0)]
    assert plans[0].reason.startswith("file_name 'frame_000000.PNG' is not <camera>/<frame>.<ext>")
    with pytest.raises(MaskFormatError, match=r"a.json: images\[0\]: file_name 'frame_000000.PNG'"):
        plan_export(images, "a.json", "coco", category="monkey", strict=True)
    # Inside a camera folder, the folder names the camera.
    inside = plan_export(images, "cam02/a.json", "coco", category="monkey", prefix="cam02", strict=True)
    assert (inside[0].camera, inside[0].frame) == ("cam02", 0)


# ------------------------------------------------------------------------------ crossview import --masks
def _import(root, out, masks, *extra):
    return main(["import", str(root / "rig" / "rig.json"), "--images", str(root / "rig" / "images"),
                 "--masks", str(masks), "--out", str(out), *extra])


def test_import_reads_a_cvat_coco_export_to_exactly_the_expected_views(scene, tmp_path, capsys):
    root, _, masks = scene
    export = tmp_path / "export"
    export.mkdir()
    (export / "instances_default.json").write_bytes(coco_bytes(cvat_coco(masks)))
    assert _import(root, tmp_path / "bad", export) == 1
    assert "the file has 2 categories ('monkey', 'person')" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
    assert _import(root, tmp_path / "out", export, "--category", "monkey") == 0
    folder = RigFolder.open(tmp_path / "out")
    expected = expected_monkey(masks)
    for camera in folder.rig.names:
        assert sorted(folder.mask_paths(camera)) == ([0] if camera in expected else [])  # frame 1: unlabeled
        if camera in expected:
            np.testing.assert_array_equal(folder.read_mask(camera, 0), expected[camera], err_msg=camera)
    assert _import(root, tmp_path / "empty", export, "--category", "monkey", "--empty-means-no-subject") == 0
    empty = RigFolder.open(tmp_path / "empty")
    assert sorted(empty.mask_paths("cam00")) == [0, 1] and not empty.read_mask("cam00", 1).any()


def test_import_reads_frame_names_palette_pngs_and_a_pattern(scene, tmp_path):
    root, _, masks = scene
    folder = tmp_path / "masks"
    for k, (camera, subject) in enumerate(masks.items()):
        for frame in (0, 1):
            path = folder / "task_1" / camera / f"frame_{frame:06d}.PNG"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(palette_png(voc_indices(subject)))
    assert _import(root, tmp_path / "out", folder) == 0
    out = RigFolder.open(tmp_path / "out")
    for camera, subject in masks.items():
        assert sorted(out.mask_paths(camera)) == [0, 1]
        np.testing.assert_array_equal(out.read_mask(camera, 0), subject & ~void_border(subject))
    flat = tmp_path / "flat"
    flat.mkdir()
    for camera, subject in masks.items():
        cv2.imwrite(str(flat / f"{camera}--0000.png"), subject.astype(np.uint8) * 255)
    assert _import(root, tmp_path / "flat-out", flat, "--name-pattern", "{camera}--{frame}.png") == 0
    assert sorted(RigFolder.open(tmp_path / "flat-out").mask_paths("cam02")) == [0]


def test_dry_run_lists_each_file_and_writes_nothing(scene, tmp_path, capsys):
    root, _, masks = scene
    folder = tmp_path / "masks"
    (folder / "cam00").mkdir(parents=True)
    (folder / "cam00" / "frame_000000.png").write_bytes(palette_png(voc_indices(masks["cam00"])))
    (folder / "cam00" / "notes.txt").write_text("drawn by A.")
    (folder / "cam09").mkdir()
    (folder / "cam09" / "000000.png").write_bytes(palette_png(voc_indices(masks["cam00"])))
    (folder / "instances.json").write_bytes(coco_bytes(cvat_coco({"cam01": masks["cam01"]})))
    capsys.readouterr()
    assert _import(root, tmp_path / "out", folder, "--dry-run", "--category", "monkey") == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines == [
        "cam00/frame_000000.png -> cam00/0",
        "cam00/notes.txt -> skipped (not a mask image (.png, .jpg, .jpeg) nor an export (.json, .xml))",
        "cam09/000000.png -> skipped (camera 'cam09' is not in the calibration (cameras: cam00, cam01, cam02, cam03))",
        "instances.json: task_7/cam01/frame_000000.PNG -> cam01/0",
        "instances.json: task_7/cam01/frame_000001.PNG -> unlabeled (listed with no annotation: unlabeled, no mask "
        "made (empty_means_no_subject makes it empty))",
        "dry run: nothing written",
    ]
    assert not (tmp_path / "out").exists()
    # The real import refuses the file that maps to no camera, naming it, and writes nothing.
    assert _import(root, tmp_path / "out", folder, "--category", "monkey") == 1
    assert "cam09/000000.png: camera 'cam09' is not in the calibration" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
