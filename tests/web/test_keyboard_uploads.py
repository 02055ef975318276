"""The flows the lab test does not cover, with the keyboard only (issue "Browser UI"): create a rig,
open the file picker by Tab and Enter/Space and upload a calibration, one video per camera and a
COCO JSON of masks through the page; launch a comparison on explicitly picked labeled cameras,
first with two bad fields (each error at its own field), then right; open a run and cancel it.

Every control is reached by Tab from where the focus is (tests/web/conftest.py ``tab_to``), never
by ``page.focus``; files are given to the chooser the key press opened, not set on the input."""
from __future__ import annotations

import json
import re
import subprocess

import cv2
import numpy as np
import pytest

from crossview.masks.rle import mask_to_counts
from tests.web.conftest import crossview, open_chooser_by_key, shot, tab_to, unlabelled_controls

CAMERAS, FRAMES = 4, 3
COCO_CAMERAS = ["cam00", "cam01", "cam02"]  # cam03 is left without masks
PICKED = ["cam01", "cam02"]
METHODS = ["no_aug", "prior", "cross"]


@pytest.fixture(scope="module")
def media(tmp_path_factory):
    """A synthetic rig as a lab would bring it: rig.json, one MJPG video per camera, one COCO file."""
    root = tmp_path_factory.mktemp("media")
    rig = root / "rig"
    subprocess.run(crossview("synth", "--rig", "dome", "--cameras", str(CAMERAS), "--frames", str(FRAMES),
                             "--size", "96x72", "--seed", "1", "--out", str(rig)), check=True, capture_output=True)
    videos = []
    for k in range(CAMERAS):
        cam = f"cam{k:02d}"
        frames = [cv2.imread(str(rig / "images" / cam / f"{f:06d}.png")) for f in range(FRAMES)]
        path = root / f"{cam}.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (96, 72))
        assert writer.isOpened()
        for frame in frames:
            writer.write(frame)
        writer.release()
        videos.append(path)
    images, annotations = [], []
    for cam in COCO_CAMERAS:
        for f in range(FRAMES):
            mask = cv2.imread(str(rig / "masks" / cam / f"{f:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
            images.append({"id": len(images) + 1, "file_name": f"cvat/{cam}/{f:06d}.png", "width": 96, "height": 72})
            annotations.append({"id": len(images), "image_id": len(images), "category_id": 1, "iscrowd": 1,
                                "segmentation": {"size": [72, 96], "counts": mask_to_counts(mask)}})
    coco = root / "annotations.json"
    coco.write_text(json.dumps({"images": images, "annotations": annotations,
                                "categories": [{"id": 1, "name": "subject"}]}))
    return {"calibration": rig / "rig.json", "videos": videos, "coco": coco}


def type_into(page, selector: str, text: str) -> None:
    """Tab to a text or number field, select what it holds and type over it."""
    tab_to(page, selector)
    page.keyboard.press("Control+A")
    page.keyboard.type(text)
    assert page.input_value(selector) == text


def wait_for_batch(page, expected: str) -> None:
    page.wait_for_function("(want) => document.querySelector('.upload-summary').textContent === want",
                           arg=expected, timeout=120_000)


def test_keyboard_only_video_and_coco_upload_and_a_launch_on_picked_cameras(service, page, media):
    page.goto(f"{service.url}/")
    page.wait_for_selector("#rig-name")
    type_into(page, "#rig-name", "lab")
    page.keyboard.press("Enter")
    page.wait_for_url(re.compile(r"#/rigs/\d+$"))
    rig_id = int(page.url.rsplit("/", 1)[1])
    page.wait_for_selector("#dropzone")

    # --- the calibration (Enter), the videos (Space), the COCO masks (Enter) ---------------------
    open_chooser_by_key(page, "#upload-files", "Enter").set_files(str(media["calibration"]))
    wait_for_batch(page, "done: 1 uploaded, 0 failed")
    page.wait_for_function(f"() => document.querySelectorAll('svg.layout .camera').length === {CAMERAS}")
    chooser = open_chooser_by_key(page, "#upload-files", " ")
    assert chooser.is_multiple()
    chooser.set_files([str(p) for p in media["videos"]])
    wait_for_batch(page, f"done: {CAMERAS} uploaded, 0 failed ({CAMERAS + 1} uploaded, 0 failed in 2 batches)")
    kinds = page.locator("table.uploads tbody tr").evaluate_all(
        "rows => rows.map((r) => [...r.cells].slice(0, 3).map((c) => c.textContent))")
    assert kinds[1:] == [[f"cam{k:02d}.avi", "video", f"cam{k:02d}"] for k in range(CAMERAS)]
    page.wait_for_function(f"() => document.querySelectorAll('table.frames td.view').length === {CAMERAS * FRAMES}")
    rig = service.api.get(f"/api/rigs/{rig_id}").json()
    assert (rig["cameras"], rig["frames"], rig["images"], rig["masks"]) == (CAMERAS, FRAMES, CAMERAS * FRAMES, 0)

    open_chooser_by_key(page, "#upload-files", "Enter").set_files(str(media["coco"]))
    wait_for_batch(page, f"done: 1 uploaded, 0 failed ({CAMERAS + 2} uploaded, 0 failed in 3 batches)")
    assert page.locator("table.uploads tbody tr").last.locator("td").nth(1).inner_text() == "mask"
    masked = len(COCO_CAMERAS) * FRAMES
    page.wait_for_function(f"() => document.querySelectorAll('table.frames td.masked').length === {masked}")
    masks = service.api.get(f"/api/rigs/{rig_id}/masks").json()
    assert sorted((m["camera"], m["frame"], m["source"]) for m in masks) == [
        (c, f, "coco") for c in COCO_CAMERAS for f in range(FRAMES)]
    assert page.locator("table.frames td.masked[data-camera=cam03]").count() == 0
    page.wait_for_function("() => [...document.querySelectorAll('table.frames img')].every((i) => i.complete && i.naturalWidth > 0)")
    page.wait_for_function("() => [...document.querySelectorAll('table.frames canvas.overlay')].length === "
                           f"{masked} && [...document.querySelectorAll('table.frames canvas.overlay')].every((c) => c.width > 0)")
    shot(page, "11-rig-video-and-coco-by-keyboard")

    # --- launch on picked cameras: two bad fields first, each at its own field ---------------------
    tab_to(page, f"a[href='#/compare/new?rig={rig_id}']")
    page.keyboard.press("Enter")
    page.wait_for_selector("form.launch #cameras .cams input")
    tab_to(page, "#mode-counts")
    page.keyboard.press("ArrowDown")  # the radio group: counts -> explicit cameras
    assert page.is_checked("#mode-cameras") and page.is_enabled("#cameras input[value=cam01]")
    assert page.is_disabled("#labeled")
    grid = page.locator("#cameras .cams label").all_inner_texts()
    assert [t.strip() for t in grid] == [f"{c} (masks)" for c in COCO_CAMERAS] + ["cam03 (no mask)"]
    for cam in PICKED:
        tab_to(page, f"#cameras input[value={cam}]")
        page.keyboard.press("Space")
        assert page.is_checked(f"#cameras input[value={cam}]")
    type_into(page, "#lambda_s", "-1")
    tab_to(page, "#preset")
    page.keyboard.press("ArrowUp")  # small -> tiny
    assert page.input_value("#preset") == "tiny"
    type_into(page, "#input_size", "64")
    type_into(page, "#iterations", "0")
    page.keyboard.press("Enter")
    page.wait_for_selector("#lambda_s-error:not(:empty)")
    page.wait_for_selector("#iterations-error:not(:empty)")
    assert page.inner_text("#lambda_s-error") == "spec field 'lambda_s': Input should be greater than or equal to 0"
    assert page.inner_text("#iterations-error") == "spec field 'iterations': Input should be greater than 0"
    assert page.get_attribute("#lambda_s", "aria-invalid") == "true"
    assert page.get_attribute("#iterations", "aria-invalid") == "true"
    assert page.inner_text("#form-error") == ""  # nothing unplaced
    assert page.evaluate("document.activeElement.id") == "lambda_s"  # the first bad field has the focus
    assert not unlabelled_controls(page)
    shot(page, "12-launch-two-field-errors")
    page.keyboard.press("Control+A")
    page.keyboard.type("0.3")
    type_into(page, "#iterations", "10")
    page.keyboard.press("Enter")
    page.wait_for_url(re.compile(r"#/comparisons/\d+$"))
    comparison_id = int(page.url.rsplit("/", 1)[1])
    comparison = service.api.get(f"/api/comparisons/{comparison_id}").json()
    assert [(r["method"], r["labeled_cameras"]) for r in comparison["runs"]] == [(m, PICKED) for m in METHODS]
    page.wait_for_function("() => document.querySelectorAll('#runs-table tbody tr[data-state=queued]').length === 3")
    shot(page, "13-comparison-on-picked-cameras")

    # --- a run page by keyboard, and its cancel button -------------------------------------------
    run_id = comparison["runs"][0]["id"]
    tab_to(page, f"#runs-table a[href='#/runs/{run_id}']")
    page.keyboard.press("Enter")
    page.wait_for_selector("main[data-loaded] #run-state")
    assert page.inner_text("#run-state") == "queued"
    tab_to(page, f"button[aria-label='Cancel run {run_id}']")
    page.keyboard.press("Enter")
    page.wait_for_function("() => document.querySelector('#run-state').textContent === 'cancelled'")
    assert service.api.get(f"/api/runs/{run_id}").json()["state"] == "cancelled"
    assert not unlabelled_controls(page)
    shot(page, "14-run-cancelled-by-keyboard")
