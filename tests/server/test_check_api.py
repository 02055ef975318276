"""The check (in the background, kept per manifest), the hull picture and the ROI estimate."""
from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from crossview.check import check_rig
from crossview.formats.rig_folder import RigFolder
from tests.server.rigdata import create_rig, loaded_rig, rig_json, upload_calibration, upload_frames
from tests.server.snapshot import unchanged


def wait_for_check(api, rig, params=None, timeout=120):
    seen = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        reply = api.get(f"/api/rigs/{rig}/check", params=params)
        seen.append(reply.status_code)
        if reply.status_code == 200:
            return reply, seen
        assert reply.status_code == 202, reply.text
        body = reply.json()
        assert body["state"] in ("queued", "running") and 0 <= body["done"] <= body["total"] == 4
        time.sleep(0.05)
    raise AssertionError("the check did not finish")


def test_check_runs_in_the_background_and_is_kept_per_manifest(api, synth_folder):
    rig = loaded_rig(api, synth_folder)
    first = api.get(f"/api/rigs/{rig['id']}/check")
    assert first.status_code == 202 and first.json()["state"] in ("queued", "running")
    reply, _ = wait_for_check(api, rig["id"])
    table = reply.json()
    assert (table["state"], table["frame"], table["manifest"]["hash"]) == ("done", 0, rig["manifest"]["hash"])
    assert [v["camera"] for v in table["views"]] == ["cam00", "cam01", "cam02", "cam03"]
    # The same table as the library's check of the same folder at the same working size.
    folder = RigFolder.open(synth_folder)
    size = tuple(table["size"])
    cams = [c.cropped((-0.5, -0.5, c.width - 0.5, c.height - 0.5), size) for c in folder.rig.cameras]
    masks = {c.name: cv2.resize(folder.read_mask(c.name, 0).astype(np.float32), size,
                                interpolation=cv2.INTER_AREA) >= 0.5 for c in folder.rig.cameras}
    expected = check_rig(cams, masks, folder.rig.roi)
    assert [(v["camera"], v["mask_pixels"], v["verdict"]) for v in table["views"]] == \
        [(r.camera, r.mask_pixels, r.verdict) for r in expected]
    np.testing.assert_allclose([v["cover"] for v in table["views"]], [r.cover for r in expected], rtol=0, atol=1e-12)
    # Kept: asked again, answered at once with the same table, and nothing written.
    with unchanged(api.services):
        again = api.get(f"/api/rigs/{rig['id']}/check")
    assert (again.status_code, again.json()) == (200, table)
    # Another frame is another check; a new manifest is another check too.
    other, _ = wait_for_check(api, rig["id"], {"frame": 1})
    assert other.json()["frame"] == 1
    api.delete(f"/api/rigs/{rig['id']}/masks/cam03/0")
    changed = api.get(f"/api/rigs/{rig['id']}/check")
    assert changed.status_code in (200, 202) and changed.json()["manifest"]["version"] == rig["manifest"]["version"] + 1
    old = api.get(f"/api/rigs/{rig['id']}/check", params={"version": rig["manifest"]["version"]})
    assert (old.status_code, old.json()) == (200, table)


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_check_refusals(api, synth_folder):
    rig = create_rig(api, "dome")
    with unchanged(api.services):
        reply = api.get(f"/api/rigs/{rig['id']}/check")
    assert (reply.status_code, reply.json()["detail"]) == (422, "frame: no frame has masks of two or more cameras")
    full = loaded_rig(api, synth_folder, name="full")
    api.patch(f"/api/rigs/{full['id']}", json={"roi": None})
    with unchanged(api.services):
        reply = api.get(f"/api/rigs/{full['id']}/check")
    assert (reply.status_code, reply.json()["detail"]) == (
        422, "roi: the rig has no ROI; set it (PATCH) or estimate it (POST .../roi/estimate) first")
    with unchanged(api.services):
        reply = api.get(f"/api/rigs/{full['id']}/check", params={"frame": 9})
    assert (reply.status_code, reply.json()["detail"]) == (
        422, "frame: frame 9 has masks of 0 camera(s); the check needs two or more")


def test_hull_picture_is_a_png_of_the_target_with_the_hull_over_it(api, synth_folder):
    rig = loaded_rig(api, synth_folder)
    reply = api.get(f"/api/rigs/{rig['id']}/frames/0/hull", params={"target": "cam01", "size": 64})
    assert (reply.status_code, reply.headers["content-type"]) == (200, "image/png")
    picture = cv2.imdecode(np.frombuffer(reply.content, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    assert picture.shape == (48, 64, 3)
    image = cv2.imread(str(synth_folder / "images" / "cam01" / "000000.png"))[:, :, ::-1].astype(int)
    mask = cv2.imread(str(synth_folder / "masks" / "cam01" / "000000.png"), cv2.IMREAD_GRAYSCALE) > 0
    tinted = np.abs(picture.astype(int) - image).sum(axis=2) > 3
    # The hull of the other views holds the target's own mask (exact synthetic calibration) ...
    assert tinted[mask].mean() > 0.95
    # ... and is a bound, not the whole picture.
    assert tinted.mean() < 0.9
    for params, detail in [({"target": "cam9"}, "target: the rig has no camera 'cam9'")]:
        bad = api.get(f"/api/rigs/{rig['id']}/frames/0/hull", params=params)
        assert (bad.status_code, bad.json()["detail"]) == (422, detail)
    bad = api.get(f"/api/rigs/{rig['id']}/frames/7/hull", params={"target": "cam00"})
    assert (bad.status_code, bad.json()["detail"]) == (422, "target: the rig has no image of camera 'cam00' at frame 7")


def test_roi_estimate_bounds_the_subject_and_sets_it(api, synth_folder):
    rig = loaded_rig(api, synth_folder)
    api.patch(f"/api/rigs/{rig['id']}", json={"roi": None})
    reply = api.post(f"/api/rigs/{rig['id']}/roi/estimate")
    assert reply.status_code == 200, reply.text
    body = reply.json()
    truth = rig_json(synth_folder)["roi"]  # the synthetic subject's motion box plus a margin
    lo, hi = np.array(body["roi"]["min"]), np.array(body["roi"]["max"])
    assert np.all(hi > lo) and body["applied"] and body["frame"] == 0
    # The subject's box at frame 0 lies inside the synthetic rig's ROI; so does most of the estimate.
    overlap = np.clip(np.minimum(hi, truth["max"]) - np.maximum(lo, truth["min"]), 0, None).prod()
    assert overlap > 0.5 * (hi - lo).prod()
    stored = api.get(f"/api/rigs/{rig['id']}").json()
    assert stored["roi"] == body["roi"] and stored["manifest"] == body["manifest"]
    dry = api.post(f"/api/rigs/{rig['id']}/roi/estimate", params={"apply": False, "frame": 1}).json()
    assert not dry["applied"] and dry["manifest"] == body["manifest"]


def test_roi_estimate_needs_two_masked_views(api, synth_folder):
    rig = create_rig(api, "dome")
    upload_calibration(api, rig["id"], synth_folder)
    upload_frames(api, rig["id"], synth_folder, ["cam00"], [0])
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{rig['id']}/roi/estimate")
    assert (reply.status_code, reply.json()["detail"]) == (422, "frame: no frame has masks of two or more cameras")


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_check_of_a_distorted_rig_is_the_library_check_with_undistortion_fill_as_no_evidence(api, tmp_path):
    import json

    from crossview.check import working_views
    from crossview.cli import main

    from crossview.synth import make_scene

    # A synthetic rig framed tightly (zoom 2) with strong pincushion distortion written into its
    # calibration: its undistorted views read from outside the image at the corners (the fill),
    # and the ROI reaches there.
    folder = make_scene("dome", cameras=4, frames=1, size=(64, 48), seed=0, zoom=2.0).write(tmp_path / "distorted")
    rig_file = json.loads((folder / "rig.json").read_text())
    for cam in rig_file["cameras"]:
        cam["dist"] = [0.8, 0.0, 0.0, 0.0, 0.0]
    (folder / "rig.json").write_text(json.dumps(rig_file))
    rig = loaded_rig(api, folder, name="distorted")
    reply, _ = wait_for_check(api, rig["id"])
    table = reply.json()
    size = tuple(table["size"])
    # The same table as `crossview check` of the same folder at the same size: one rule.
    out = tmp_path / "check.json"
    main(["check", str(folder), "--size", f"{size[0]}x{size[1]}", "--json", str(out)])
    library = json.loads(out.read_text())["views"]
    assert [(v["camera"], v["mask_pixels"], v["verdict"]) for v in table["views"]] == \
        [(v["camera"], v["mask_pixels"], v["verdict"]) for v in library]
    np.testing.assert_allclose([(v["cover"], v["excess"]) for v in table["views"]],
                               [(v["cover"], v["excess"]) for v in library], rtol=0, atol=1e-12)
    # And the fill matters here: read as background it would carve the hull and count as image.
    folder_rig = RigFolder.open(folder)
    cams, masks, in_image = working_views(folder_rig.rig.cameras,
                                          {c.name: folder_rig.read_mask(c.name, 0) for c in folder_rig.rig.cameras},
                                          size)
    assert in_image and not all(v.all() for v in in_image.values())
    as_background = check_rig(cams, masks, folder_rig.rig.roi, find_culprits=False)
    assert max(abs(r.excess - v["excess"]) for r, v in zip(as_background, table["views"])) > 0.02
