"""POST /api/rigs/{rig}/masks over REST (a real server) with exports written to the tools'
documented formats (tests/support/mask_exports.py): a CVAT-style COCO export (every frame listed,
one annotated; two categories and a void one; frame_N names in a task folder) and VOC palette
PNGs. Each imports to exactly the expected labeled views and pixels; an unannotated image never
becomes a labeled empty mask; a dry run answers the mapping and stores nothing."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.server.rigdata import framed_rig, mask_path, stored_masks
from tests.server.snapshot import unchanged
from tests.support.mask_exports import coco_bytes, cvat_coco, expected_monkey, palette_png, voc_indices, void_border

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # pycocotools under numpy 2
CAMS = ["cam00", "cam01", "cam02", "cam03"]


@pytest.fixture
def framed(api, synth_folder):
    """A rig with the synthetic calibration and both frames' images, no masks."""
    return framed_rig(api, synth_folder, CAMS)


def _truth(folder, camera, frame=0) -> np.ndarray:
    return cv2.imread(str(mask_path(folder, camera, frame)), cv2.IMREAD_GRAYSCALE) > 0


_stored = stored_masks


def _post(api, rig, files, **data):
    return api.post(f"/api/rigs/{rig}/masks", files=files, data=data)


def _coco_file(doc):
    return [("files", ("instances_default.json", coco_bytes(doc), "application/json"))]


def test_a_cvat_coco_export_imports_only_its_labeled_views_pixel_for_pixel(api, synth_folder, framed):
    masks = {c: _truth(synth_folder, c) for c in CAMS[:3]}
    doc = cvat_coco(masks)
    with unchanged(api.services):
        refused = _post(api, framed, _coco_file(doc))
    assert (refused.status_code, refused.json()["detail"]) == (
        422, "files[0] (instances_default.json): the file has 2 categories ('monkey', 'person'); choose the "
             "subject's with category")
    reply = _post(api, framed, _coco_file(doc), category="monkey")
    assert reply.status_code == 200, reply.text
    assert reply.json()["masks"] == 3  # frame 1 of each camera is listed without annotations: unlabeled
    stored = _stored(api, framed)
    assert sorted(stored) == [(c, 0) for c in CAMS[:3]]
    for camera, expected in expected_monkey(masks).items():
        np.testing.assert_array_equal(stored[(camera, 0)], expected, err_msg=camera)
    assert not stored[("cam01", 0)][:, 20:24].any()  # the void band is never subject


def test_empty_means_no_subject_makes_the_unannotated_frames_empty_masks(api, synth_folder, framed):
    masks = {c: _truth(synth_folder, c) for c in CAMS[:3]}
    reply = _post(api, framed, _coco_file(cvat_coco(masks)), category="person", empty_means_no_subject="true")
    assert reply.status_code == 200, reply.text
    stored = _stored(api, framed)
    assert sorted(stored) == sorted((c, f) for c in CAMS[:3] for f in (0, 1))
    assert not any(stored[(c, 1)].any() for c in CAMS[:3])
    assert stored[("cam00", 0)].sum() == 20 and not stored[("cam01", 0)].any()  # labeled, no person there


def test_an_export_of_unannotated_frames_only_stores_nothing(api, synth_folder, framed):
    doc = cvat_coco({"cam00": _truth(synth_folder, "cam00")}, annotated_frame=5)
    with unchanged(api.services):
        reply = _post(api, framed, _coco_file(doc), category="monkey")
    assert (reply.status_code, reply.json()["detail"]) == (
        422, "files: no mask to store (every image is unlabeled; empty_means_no_subject=true stores them as empty "
             "masks)")


def test_palette_pngs_void_border_is_never_subject(api, synth_folder, framed):
    files, cameras = [], []
    for camera in CAMS:
        files.append(("files", (f"{camera}.png", palette_png(voc_indices(_truth(synth_folder, camera))), "image/png")))
        cameras.append(camera)
    reply = _post(api, framed, files, camera=cameras, frame=["0"] * 4)
    assert reply.status_code == 200, reply.text
    stored = _stored(api, framed)
    for camera in CAMS:
        truth = _truth(synth_folder, camera)
        np.testing.assert_array_equal(stored[(camera, 0)], truth & ~void_border(truth), err_msg=camera)


def _png(array: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", array)  # array in OpenCV's channel order (BGR, BGRA)
    assert ok
    return buf.tobytes()


def test_rgba_masks_read_as_they_look(api, synth_folder, framed):
    # Editors export RGBA: opaque black is background (as it looks), and so is every fully
    # transparent pixel of a cut-out, whatever colour it holds. Read as "any channel nonzero", the
    # alpha alone made every pixel subject.
    truths = {c: _truth(synth_folder, c) for c in CAMS[:2]}
    opaque = np.zeros(truths["cam00"].shape + (4,), np.uint8)
    opaque[..., 3] = 255
    opaque[truths["cam00"], :3] = 255
    cutout = np.zeros(truths["cam01"].shape + (4,), np.uint8)
    cutout[..., :3] = (0, 200, 90)  # a colour under the transparent background too
    cutout[truths["cam01"], 3] = 255
    files = [("files", ("cam00.png", _png(opaque), "image/png")), ("files", ("cam01.png", _png(cutout), "image/png"))]
    reply = _post(api, framed, files, camera=["cam00", "cam01"], frame=["0", "0"])
    assert reply.status_code == 200, reply.text
    stored = _stored(api, framed)
    for camera, truth in truths.items():
        np.testing.assert_array_equal(stored[(camera, 0)], truth, err_msg=camera)


def test_png_file_names_map_by_a_name_pattern(api, synth_folder, framed):
    files = [("files", (f"{c}_frame_{f:06d}.PNG", mask_path(synth_folder, c, f).read_bytes(), "image/png"))
             for c in CAMS for f in (0, 1)]
    odd = files + [("files", ("cam00-7.png", mask_path(synth_folder, "cam00", 0).read_bytes(), "image/png"))]
    with unchanged(api.services):
        dry = _post(api, framed, odd, name_pattern="{camera}_frame_{frame}.png", dry_run="true")
    assert dry.status_code == 200, dry.text
    assert [(p["camera"], p["frame"]) for p in dry.json()[:2]] == [("cam00", 0), ("cam00", 1)]
    assert dry.json()[-1] == {"file": "files[8] (cam00-7.png)", "verdict": "skipped", "camera": None, "frame": None,
                              "reason": "file name 'cam00-7.png' does not match the name pattern "
                                        "'{camera}_frame_{frame}.png'"}
    reply = _post(api, framed, files, name_pattern="{camera}_frame_{frame}.png")
    assert reply.status_code == 200, reply.text
    stored = _stored(api, framed)
    assert sorted(stored) == sorted((c, f) for c in CAMS for f in (0, 1))
    np.testing.assert_array_equal(stored[("cam02", 1)], _truth(synth_folder, "cam02", 1))


def test_a_dry_run_answers_the_mapping_and_stores_nothing(api, synth_folder, framed):
    masks = {"cam00": _truth(synth_folder, "cam00"), "cam09": _truth(synth_folder, "cam01")}
    doc = cvat_coco(masks)
    doc["images"].append({"id": 99, "file_name": "loose.png", "width": 64, "height": 48})
    doc["annotations"].append({"id": 99, "image_id": 99, "category_id": 1, "segmentation": [[0, 0, 4, 0, 4, 4]]})
    files = _coco_file(doc) + [("files", ("m.png", mask_path(synth_folder, "cam01", 0).read_bytes(), "image/png"))]
    with unchanged(api.services):
        reply = _post(api, framed, files, camera=["cam01"], frame=["0"], category="monkey", dry_run="true")
    assert reply.status_code == 200, reply.text
    what = "files[0] (instances_default.json)"
    assert reply.json() == [
        {"file": f"{what}: task_7/cam00/frame_000000.PNG", "verdict": "mask", "camera": "cam00", "frame": 0,
         "reason": ""},
        {"file": f"{what}: task_7/cam00/frame_000001.PNG", "verdict": "unlabeled", "camera": None, "frame": None,
         "reason": "listed with no annotation: unlabeled, no mask made (empty_means_no_subject makes it empty)"},
        {"file": f"{what}: task_7/cam09/frame_000000.PNG", "verdict": "skipped", "camera": "cam09", "frame": 0,
         "reason": "the rig has no camera 'cam09' (cameras: cam00, cam01, cam02, cam03)"},
        {"file": f"{what}: task_7/cam09/frame_000001.PNG", "verdict": "unlabeled", "camera": None, "frame": None,
         "reason": "listed with no annotation: unlabeled, no mask made (empty_means_no_subject makes it empty)"},
        {"file": f"{what}: loose.png", "verdict": "skipped", "camera": None, "frame": None,
         "reason": "file_name 'loose.png' is not <camera>/<frame>.<ext>"},
        {"file": "files[1] (m.png)", "verdict": "mask", "camera": "cam01", "frame": 0, "reason": ""},
    ]
    # The same upload for real is refused whole, naming the first record that maps to no view.
    with unchanged(api.services):
        real = _post(api, framed, files, camera=["cam01"], frame=["0"], category="monkey")
    assert (real.status_code, real.json()["detail"]) == (
        422, f"{what}: images[4]: file_name 'loose.png' is not <camera>/<frame>.<ext>")


@pytest.mark.parametrize("data, detail", [
    ({"name_pattern": "{camera}.png"}, "name_pattern: '{camera}.png' needs {camera} and {frame}, each once (e.g. "
                                       "'{camera}/frame_{frame}.png')"),
    ({"category": "dog"}, "files[0] (instances_default.json): category 'dog' is not one of the file's categories: "
                          "'monkey', 'person'"),
])
def test_bad_options_are_refused_naming_them(api, synth_folder, framed, data, detail):
    with unchanged(api.services):
        reply = _post(api, framed, _coco_file(cvat_coco({"cam00": _truth(synth_folder, "cam00")})), **data)
    assert (reply.status_code, reply.json()["detail"]) == (422, detail)
