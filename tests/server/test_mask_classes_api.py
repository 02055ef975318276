"""A rig of several classes over REST (a real server; issue 25): the rig and its manifest keep and
answer their classes (with each class's colour), a rig.json upload keeps them, mask uploads
through the one code path store class maps (COCO categories and palette PNGs by name, a category
that is no class refused naming it unless class_map maps it), a dry run counts each class's
pixels and the overlaps, and every refusal leaves the store as it was. A rig of one class
answers and hashes exactly as before (its tests are unchanged)."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from crossview.classes import CLASS_COLORS
from crossview.masks.class_ids import category_ids, render_classes
from crossview.masks.coco import read_coco
from tests.server.rigdata import create_rig, files_of, mask_path, rig_json, upload_frames
from tests.server.snapshot import unchanged
from tests.support.mask_exports import coco_bytes, cvat_coco, palette_png, rectangle

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # pycocotools under numpy 2
CAMS = ["cam00", "cam01", "cam02", "cam03"]
CLASSES = ["monkey", "person"]


def _truth(folder, camera, frame=0) -> np.ndarray:
    return cv2.imread(str(mask_path(folder, camera, frame)), cv2.IMREAD_GRAYSCALE) > 0


def _class_rig(api, folder, tmp_path, classes=CLASSES, name="pair") -> int:
    """A rig whose rig.json names ``classes`` (as ``crossview push`` uploads it), both frames' images."""
    doc = {**rig_json(folder), "classes": classes}
    (tmp_path / "rig.json").write_text(json.dumps(doc))
    rig = create_rig(api, name)
    reply = api.post(f"/api/rigs/{rig['id']}/calibration", files=files_of([tmp_path / "rig.json"]))
    assert reply.status_code == 200, reply.text
    upload_frames(api, rig["id"], folder, CAMS, [0, 1])
    return rig["id"]


def _class_maps(api, rig) -> dict:
    out = {}
    for entry in api.get(f"/api/rigs/{rig}/masks").json():
        out[(entry["camera"], entry["frame"])] = cv2.imdecode(np.frombuffer(api.get(entry["url"]).content, np.uint8),
                                                              cv2.IMREAD_UNCHANGED)
    return out


def _overlapping_doc(masks):
    """cvat_coco's export, its person box put over the middle of each annotated monkey."""
    doc = cvat_coco(masks)
    subject = next(iter(masks.values()))
    ys, xs = np.nonzero(subject)
    cx, cy = float(xs.mean()), float(ys.mean())
    for annotation in doc["annotations"]:
        if annotation["category_id"] == 2:
            annotation["segmentation"] = [rectangle(cx - 3, cy - 3, cx + 3, cy + 3)]
    return doc


def _coco_file(doc):
    return [("files", ("instances_default.json", coco_bytes(doc), "application/json"))]


def _expected(doc, classes=CLASSES, class_map=None) -> dict:
    images = read_coco(coco_bytes(doc), "x.json", max_pixels=10**7, max_parse_bytes=1 << 30)
    ids = category_ids(images, tuple(classes), class_map or {}, "x.json")
    out = {}
    for image in images:
        view = render_classes(image, ids)
        if view is not None:
            camera = image.source.split("/")[1]
            out[(camera, 0)] = view
    return out


def test_the_rig_and_its_manifest_answer_their_classes_and_colours(api, synth_folder, tmp_path):
    rig = _class_rig(api, synth_folder, tmp_path)
    want = [{"id": 1, "name": "monkey", "color": CLASS_COLORS[0]}, {"id": 2, "name": "person", "color": CLASS_COLORS[1]}]
    assert api.get(f"/api/rigs/{rig}").json()["classes"] == want
    manifest = api.get(f"/api/rigs/{rig}/manifest").json()
    assert manifest["classes"] == want
    assert [r["classes"] for r in api.get("/api/rigs").json() if r["id"] == rig] == [want]
    created = create_rig(api, "made", classes=["a", "b", "c"])
    assert [c["name"] for c in created["classes"]] == ["a", "b", "c"]
    one = create_rig(api, "single")
    assert one["classes"] == [] and api.get(f"/api/rigs/{one['id']}/manifest").json()["classes"] == []


def test_classes_change_the_hash_and_one_class_keeps_it(api):
    from crossview.server.core.manifest import manifest_hash

    one = create_rig(api, "one")
    two = create_rig(api, "two", classes=["a", "b"])
    assert one["manifest"]["hash"] == manifest_hash((), None, (), ())  # as before classes existed
    assert two["manifest"]["hash"] == manifest_hash((), None, (), (), ("a", "b")) != one["manifest"]["hash"]


@pytest.mark.parametrize("classes, said", [
    (["void"], "reserved"), (["a", "a"], "duplicate"), (["../x"], "not a name"),
    ([f"c{i}" for i in range(9)], "at most 8"), ("ab", "list"),
])
def test_bad_classes_are_refused_naming_the_field_and_store_nothing(api, classes, said):
    with unchanged(api.services):
        reply = api.post("/api/rigs", json={"name": "bad", "classes": classes})
    assert reply.status_code == 422 and "classes" in reply.text and said in reply.text, reply.text


def test_a_rig_json_with_bad_classes_is_refused_naming_it(api, synth_folder, tmp_path):
    rig = create_rig(api, "r")
    (tmp_path / "rig.json").write_text(json.dumps({**rig_json(synth_folder), "classes": ["background"]}))
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{rig['id']}/calibration", files=files_of([tmp_path / "rig.json"]))
    assert reply.status_code == 422 and "classes[0]" in reply.json()["detail"] and "reserved" in reply.text


def test_a_coco_export_stores_class_maps_pixel_for_pixel(api, synth_folder, tmp_path):
    rig = _class_rig(api, synth_folder, tmp_path)
    masks = {c: _truth(synth_folder, c) for c in CAMS[:3]}
    doc = _overlapping_doc(masks)
    reply = api.post(f"/api/rigs/{rig}/masks", files=_coco_file(doc))
    assert reply.status_code == 200, reply.text
    stored = _class_maps(api, rig)
    expected = _expected(doc)
    assert sorted(stored) == sorted(expected) == [(c, 0) for c in CAMS[:3]]
    for key, view in expected.items():
        assert stored[key].dtype == np.uint8 and stored[key].ndim == 2
        np.testing.assert_array_equal(stored[key], view.labels, err_msg=str(key))
        assert set(np.unique(stored[key])) <= {0, 1, 2}
    assert (stored[("cam00", 0)] == 2).any() and (stored[("cam00", 0)] == 1).any()
    entries = {(e["camera"], e["frame"]): e for e in api.get(f"/api/rigs/{rig}/masks").json()}
    assert entries[("cam00", 0)]["pixels"] == int(np.count_nonzero(expected[("cam00", 0)].labels))
    assert entries[("cam01", 0)]["ignore_pixels"] > 0  # the void band: ignored pixels, as for one class


def test_a_category_that_is_no_class_is_refused_naming_it_unless_mapped(api, synth_folder, tmp_path):
    rig = _class_rig(api, synth_folder, tmp_path, classes=["monkey"])
    masks = {c: _truth(synth_folder, c) for c in CAMS[:3]}
    doc = cvat_coco(masks)
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{rig}/masks", files=_coco_file(doc))
        assert reply.status_code == 422
        assert reply.json()["detail"].startswith("files[0] (instances_default.json): category 'person' is not a "
                                                 "class of the rig (classes: monkey); map it with class_map")
        for bad, said in [(["person"], "class_map[0]: 'person': expected category=class"),
                          (["person=dog"], "person=dog: 'dog' is not a class of the rig"),
                          ([f"c{i}=monkey" for i in range(65)], "more than 64")]:
            reply = api.post(f"/api/rigs/{rig}/masks", files=_coco_file(doc), data={"class_map": bad})
            assert reply.status_code == 422 and said in reply.json()["detail"], reply.text
        reply = api.post(f"/api/rigs/{rig}/masks", files=_coco_file(doc), data={"category": "monkey"})
        assert reply.status_code == 422 and "category: 'monkey': a rig of classes" in reply.json()["detail"]
    reply = api.post(f"/api/rigs/{rig}/masks", files=_coco_file(doc), data={"class_map": ["person=void"]})
    assert reply.status_code == 200, reply.text
    stored = _class_maps(api, rig)
    for key, view in _expected(doc, ["monkey"], {"person": "void"}).items():
        np.testing.assert_array_equal(stored[key], view.labels)


def test_a_dry_run_counts_each_class_and_the_overlaps_and_stores_nothing(api, synth_folder, tmp_path):
    rig = _class_rig(api, synth_folder, tmp_path)
    masks = {c: _truth(synth_folder, c) for c in CAMS[:3]}
    doc = _overlapping_doc(masks)
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{rig}/masks", files=_coco_file(doc), data={"dry_run": "true"})
    assert reply.status_code == 200, reply.text
    plans = {(p["camera"], p["frame"]): p for p in reply.json() if p["verdict"] == "mask"}
    expected = _expected(doc)
    for key, view in expected.items():
        counts = np.bincount(view.labels.ravel(), minlength=3)
        assert plans[key]["class_pixels"] == {"monkey": int(counts[1]), "person": int(counts[2])}
        assert plans[key]["overlaps"] == view.overlaps
    assert plans[("cam00", 0)]["overlaps"] > 0
    unlabeled = [p for p in reply.json() if p["verdict"] == "unlabeled"]
    assert unlabeled and "class_pixels" not in unlabeled[0]


def test_palette_pngs_store_their_class_ids_and_a_binary_mask_is_refused(api, synth_folder, tmp_path):
    rig = _class_rig(api, synth_folder, tmp_path)
    indices = np.zeros((48, 64), np.uint8)
    indices[5:20, 5:30] = 1
    indices[25:40, 20:50] = 2
    indices[0, :] = 255
    files = [("files", ("m.png", palette_png(indices), "image/png"))]
    reply = api.post(f"/api/rigs/{rig}/masks", files=files, data={"camera": ["cam01"], "frame": ["0"]})
    assert reply.status_code == 200, reply.text
    stored = _class_maps(api, rig)[("cam01", 0)]
    np.testing.assert_array_equal(stored, np.where(indices == 255, 0, indices))
    binary = (indices == 1).astype(np.uint8) * 255
    ok, png = cv2.imencode(".png", binary)
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{rig}/masks", files=[("files", ("b.png", png.tobytes(), "image/png"))],
                         data={"camera": ["cam02"], "frame": ["0"]})
    assert reply.status_code == 422
    assert reply.json()["detail"].startswith("files[0] (b.png): value 255 is not a class id (0 background, 1..2: "
                                             "monkey, person)")


def test_the_classes_change_only_while_the_rig_has_no_masks(api, synth_folder, tmp_path):
    rig = _class_rig(api, synth_folder, tmp_path)
    reply = api.patch(f"/api/rigs/{rig}", json={"classes": ["monkey", "person", "cat"]})
    assert reply.status_code == 200 and len(reply.json()["classes"]) == 3
    indices = np.zeros((48, 64), np.uint8)
    indices[5:20, 5:30] = 3
    reply = api.post(f"/api/rigs/{rig}/masks", files=[("files", ("m.png", palette_png(indices), "image/png"))],
                     data={"camera": ["cam00"], "frame": ["0"]})
    assert reply.status_code == 200, reply.text
    with unchanged(api.services):
        reply = api.patch(f"/api/rigs/{rig}", json={"classes": ["monkey"]})
        assert reply.status_code == 422
        assert "classes: the rig has 1 mask(s) made for its classes (monkey, person, cat)" in reply.json()["detail"]
        (tmp_path / "rig.json").write_text(json.dumps({**rig_json(synth_folder), "classes": ["a", "b"]}))
        reply = api.post(f"/api/rigs/{rig}/calibration", files=files_of([tmp_path / "rig.json"]))
        assert reply.status_code == 422 and "calibration: classes: the rig has 1 mask(s)" in reply.json()["detail"]
    # A calibration that names no classes keeps the rig's.
    reply = api.post(f"/api/rigs/{rig}/calibration", files=files_of([synth_folder / "rig.json"]))
    assert reply.status_code == 200
    assert [c["name"] for c in api.get(f"/api/rigs/{rig}").json()["classes"]] == ["monkey", "person", "cat"]


def _finish_with_predictions(services, run_id: int, zip_bytes: bytes) -> None:
    from crossview.server.store.predictions import PREDICTIONS_KEY, store_predictions

    worker = services.runs.register_worker(f"w{run_id}")
    assert services.runs.claim(worker, lease_seconds=60).id == run_id
    result = {"metrics": {"iou": 0.5, "pixel_acc": 0.9, "iou_full": 0.5, "pixel_acc_full": 0.9, "views": 2},
              "per_camera": {},
              PREDICTIONS_KEY: store_predictions(services.db, services.blobs,
                                                 services.blobs.stage_bytes(zip_bytes, "application/zip"))}
    services.runs.finish(run_id, worker, 1, "succeeded", result=result)


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)  # a blob read and bytes written
def test_a_class_runs_predictions_export_a_category_per_class_and_upload_back(api, synth_folder, tmp_path):
    import io
    import zipfile

    from crossview.masks.coco import read_coco
    from crossview.masks.cvat import read_cvat
    from crossview.masks.labelstudio import read_labelstudio
    from tests.worker.service import queue_runs

    rig = _class_rig(api, synth_folder, tmp_path)
    indices = np.zeros((48, 64), np.uint8)
    indices[5:20, 5:30] = 1
    reply = api.post(f"/api/rigs/{rig}/masks", files=[("files", ("m.png", palette_png(indices), "image/png"))],
                     data={"camera": ["cam00"], "frame": ["0"]})
    assert reply.status_code == 200
    (run,) = queue_runs(api.services, {"id": rig}, [("no_aug", ["cam00"])])
    predicted = {}
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for k, camera in enumerate(CAMS):
            labels = np.zeros((48, 64), np.uint8)
            labels[4 + k:20, 6:30] = 1
            labels[22:40, 10 + k:50] = 2 if k != 3 else 0
            predicted[camera] = labels
            archive.writestr(f"masks/{camera}/000000.png", cv2.imencode(".png", labels)[1].tobytes())
    _finish_with_predictions(api.services, run, buffer.getvalue())
    readers = {"coco-rle": read_coco, "coco-polygons": read_coco, "cvat": read_cvat, "labelstudio": read_labelstudio}
    for fmt, reader in readers.items():
        reply = api.get(f"/api/runs/{run}/predictions", params={"format": fmt})
        assert reply.status_code == 200, reply.text
        images = reader(reply.content, fmt, max_pixels=10**6, max_parse_bytes=1 << 24)
        names = {s.category for i in images for s in i.shapes}
        assert names == set(CLASSES), fmt
    # The COCO file uploaded back stores exactly the predicted class maps.
    coco = api.get(f"/api/runs/{run}/predictions", params={"format": "coco-rle"}).content
    reply = api.post(f"/api/rigs/{rig}/masks", files=[("files", ("p.json", coco, "application/json"))])
    assert reply.status_code == 200, reply.text
    stored = _class_maps(api, rig)
    for camera, labels in predicted.items():
        np.testing.assert_array_equal(stored[(camera, 0)], labels, err_msg=camera)


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_crossview_push_of_a_class_rig_keeps_its_classes_and_class_maps(api, synth_folder, tmp_path):
    import shutil
    import subprocess
    import sys

    from crossview.formats.rig_folder import RigFolder, write_class_map

    folder = tmp_path / "pair"
    shutil.copytree(synth_folder, folder)
    (folder / "rig.json").write_text(json.dumps({**rig_json(synth_folder), "classes": CLASSES}))
    maps = {}
    for k, camera in enumerate(CAMS):
        labels = (RigFolder.open(synth_folder).read_mask(camera, 0).astype(np.uint8)) * (1 + k % 2)
        write_class_map(folder, camera, 0, labels, tuple(CLASSES))
        write_class_map(folder, camera, 1, labels, tuple(CLASSES))
        maps[(camera, 0)] = labels
    pushed = subprocess.run([sys.executable, "-m", "crossview.cli", "push", str(folder), "--server", api.server.url,
                             "--name", "pair"], capture_output=True, text=True, timeout=300)
    assert pushed.returncode == 0, pushed.stderr
    rig = api.get("/api/rigs/pair").json()
    assert [c["name"] for c in rig["classes"]] == CLASSES
    stored = _class_maps(api, rig["id"])
    for key, labels in maps.items():
        np.testing.assert_array_equal(stored[key], labels, err_msg=str(key))


def test_a_gray_class_map_as_the_editor_saves_it_is_stored_and_a_value_over_k_refused(api, synth_folder, tmp_path):
    """The mask editor saves a class rig's view as an 8-bit gray PNG of class ids with its camera
    and frame (web/static/js/editor/png.js): stored pixel for pixel as a new manifest version; a
    value over K is refused with a 422 naming the file field, and nothing is stored."""
    rig = _class_rig(api, synth_folder, tmp_path)
    version = api.get(f"/api/rigs/{rig}/manifest").json()["version"]
    labels = np.zeros((48, 64), np.uint8)
    labels[5:20, 5:30] = 1
    labels[25:40, 20:50] = 2
    ok, png = cv2.imencode(".png", labels)
    reply = api.post(f"/api/rigs/{rig}/masks", files=[("files", ("cam00-000000.png", png.tobytes(), "image/png"))],
                     data={"camera": ["cam00"], "frame": ["0"]})
    assert reply.status_code == 200, reply.text
    assert reply.json()["version"] == version + 1
    np.testing.assert_array_equal(_class_maps(api, rig)[("cam00", 0)], labels)
    labels[0, 0] = 3
    ok, png = cv2.imencode(".png", labels)
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{rig}/masks", files=[("files", ("cam01-000000.png", png.tobytes(), "image/png"))],
                         data={"camera": ["cam01"], "frame": ["0"]})
    assert reply.status_code == 422
    assert reply.json()["detail"].startswith("files[0] (cam01-000000.png): value 3 is not a class id (0 background, "
                                             "1..2: monkey, person)"), reply.text
