"""Rigs and calibrations over HTTP: exact status codes and details; a refused request changes nothing."""
from __future__ import annotations

import json

import numpy as np
import pytest

from crossview.server.store.runs import NewRun
from tests.server.rigdata import create_rig, files_of, rig_json, upload_calibration
from tests.server.snapshot import unchanged


def test_create_list_read_rename_and_delete_a_rig(api):
    rig = create_rig(api, "dome", roi={"min": [-1, -1, 0], "max": [1, 1, 2]})
    assert (rig["name"], rig["cameras"], rig["frames"], rig["manifest"]["version"]) == ("dome", 0, 0, 1)
    assert rig["roi"] == {"min": [-1.0, -1.0, 0.0], "max": [1.0, 1.0, 2.0]}
    assert [r["id"] for r in api.get("/api/rigs").json()] == [rig["id"]]
    assert api.get(f"/api/rigs/{rig['id']}").json() == rig
    assert api.get("/api/rigs/dome").json() == rig
    renamed = api.patch(f"/api/rigs/{rig['id']}", json={"name": "dome-2"}).json()
    assert renamed["name"] == "dome-2" and renamed["manifest"] == rig["manifest"]  # a name is not content
    moved = api.patch("/api/rigs/dome-2", json={"roi": {"min": [0, 0, 0], "max": [1, 2, 3]}}).json()
    assert moved["manifest"]["version"] == 2 and moved["manifest"]["hash"] != rig["manifest"]["hash"]
    cleared = api.patch("/api/rigs/dome-2", json={"roi": None}).json()
    assert cleared["roi"] is None and cleared["manifest"]["version"] == 3
    assert api.delete(f"/api/rigs/{rig['id']}").status_code == 204
    missing = api.get(f"/api/rigs/{rig['id']}")
    assert (missing.status_code, missing.json()) == (404, {"detail": f"rig '{rig['id']}' not found"})


@pytest.mark.parametrize("body, status, detail", [
    ({"name": "dome"}, 409, "name: a rig named 'dome' exists"),
    ({"name": "../etc"}, 422, "name"),
    ({"name": "123"}, 422, "a rig name cannot be all digits"),
    ({"name": "x", "roi": {"min": [0, 0, 0], "max": [1, 0, 1]}}, 422, "max must exceed min on every axis"),
    ({"name": "x", "roi": {"min": [0, 0], "max": [1, 1, 1]}}, 422, "roi"),
    ({"name": "x", "colour": "red"}, 422, "colour"),
])
def test_refused_rig_bodies_change_nothing(api, body, status, detail):
    create_rig(api, "dome")
    with unchanged(api.services):
        reply = api.post("/api/rigs", json=body)
    assert reply.status_code == status
    assert detail in json.dumps(reply.json()["detail"])


def test_unknown_rigs_answer_404_everywhere(api):
    for method, path in [("GET", "/api/rigs/nope"), ("PATCH", "/api/rigs/nope"), ("DELETE", "/api/rigs/7"),
                         ("GET", "/api/rigs/nope/cameras"), ("GET", "/api/rigs/nope/frames"),
                         ("GET", "/api/rigs/nope/masks"), ("GET", "/api/rigs/nope/check")]:
        with unchanged(api.services):
            reply = api.request(method, path, json={} if method == "PATCH" else None)
        assert reply.status_code == 404, (method, path, reply.text)
        assert reply.json()["detail"] in ("rig 'nope' not found", "rig '7' not found")


def test_deleting_a_rig_that_runs_use_answers_409_naming_them(api):
    rig = create_rig(api, "dome")
    manifest = api.services.rigs.manifest(rig["id"])
    runs = api.services.runs.create([NewRun(rig["id"], manifest.id, manifest.hash, {}, m, ["cam00"])
                                     for m in ("no_aug", "cross")])
    with unchanged(api.services):
        reply = api.delete(f"/api/rigs/{rig['id']}")
    assert reply.status_code == 409
    assert reply.json()["detail"] == {"message": "rig 'dome' is used by 2 run(s); delete is refused",
                                      "runs": [r.id for r in runs]}


# ------------------------------------------------------------------------------ calibration
def test_a_calibration_replaces_the_cameras_in_a_new_manifest(api, synth_folder):
    rig = create_rig(api, "dome")
    change = upload_calibration(api, rig["id"], synth_folder)
    assert (change["version"], change["cameras"], change["change"]) == (2, 4, "calibration: 4 camera(s)")
    expected = rig_json(synth_folder)
    cameras = api.get(f"/api/rigs/{rig['id']}/cameras").json()
    assert [c["name"] for c in cameras] == [c["name"] for c in expected["cameras"]]
    for got, want in zip(cameras, expected["cameras"]):
        np.testing.assert_allclose(got["K"], want["K"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(got["R"], want["R"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(got["t"], want["t"], rtol=0, atol=1e-12)
    # rig.json carries an ROI, and it comes along.
    assert api.get(f"/api/rigs/{rig['id']}").json()["roi"] == expected["roi"]
    # The first manifest is still there, with no cameras: a change never edits a manifest.
    assert api.get(f"/api/rigs/{rig['id']}/manifest", params={"version": 1}).json()["cameras"] == []


def _write_format(kind: str, rig, folder):
    from crossview.formats.colmap import write_colmap_text
    from crossview.formats.middlebury import write_middlebury_par
    from crossview.formats.nerfstudio import write_nerfstudio
    from crossview.formats.opencv import write_opencv
    from crossview.formats.panoptic import write_panoptic

    if kind == "colmap":
        out = write_colmap_text(rig, folder)
        return [out / "cameras.txt", out / "images.txt"] if out.is_dir() else [out, out.parent / "images.txt"]
    writers = {"opencv": lambda: write_opencv(rig, folder / "calib.yaml"),
               "nerfstudio": lambda: write_nerfstudio(rig, folder / "transforms.json"),
               "panoptic": lambda: write_panoptic(rig, folder / "calibration_x.json"),
               "middlebury": lambda: write_middlebury_par(rig, folder / "ring_par.txt")}
    return [writers[kind]()]


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
@pytest.mark.parametrize("kind", ["opencv", "colmap", "nerfstudio", "panoptic", "middlebury"])
def test_every_library_format_is_read_detected_from_the_file(api, synth_folder, tmp_path, kind):
    from crossview.formats.rig_folder import read_rig_json

    rig = read_rig_json(synth_folder)
    paths = _write_format(kind, rig, tmp_path)
    created = create_rig(api, "dome")
    params = {"width": 64, "height": 48} if kind == "middlebury" else {}
    reply = api.post(f"/api/rigs/{created['id']}/calibration", files=files_of(paths), params=params)
    assert reply.status_code == 200, reply.text
    cameras = api.get(f"/api/rigs/{created['id']}/cameras").json()
    assert len(cameras) == len(rig.cameras)
    for got, want in zip(sorted(cameras, key=lambda c: c["name"]), sorted(rig.cameras, key=lambda c: c.name)):
        assert (got["width"], got["height"]) == (want.width, want.height)
        np.testing.assert_allclose(got["K"], want.K, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(got["R"], want.R, rtol=0, atol=1e-6)
        np.testing.assert_allclose(got["t"], want.t, rtol=0, atol=1e-6)


def _bad_rotation(folder):
    data = rig_json(folder)
    data["cameras"][1]["R"] = [[1, 0, 0], [0, 1, 0], [0, 0, 2]]
    return json.dumps(data).encode()


@pytest.mark.parametrize("name, content, params, detail", [
    ("rig.json", "bad-rotation", {}, "camera 'cam01' in rig.json: field 'R': not a rotation"),
    ("notes.txt", b"the cameras are on the wall\n", {}, "calibration: notes.txt: unknown calibration format"),
    ("rig.json", b"{not json", {}, "calibration: rig.json: not valid JSON"),
    ("../rig.json", "good", {}, "files[0]: file name '../rig.json' is not a plain file name"),
    (".hidden.json", "good", {}, "is not a plain file name"),
    ("rig.json", "good", {"format": "colmap"}, "calibration:"),
    ("rig.json", "good", {"format": "bogus"}, "format"),
])
def test_refused_calibrations_change_nothing(api, synth_folder, name, content, params, detail):
    rig = create_rig(api, "dome")
    if content == "good":
        content = (synth_folder / "rig.json").read_bytes()
    elif content == "bad-rotation":
        content = _bad_rotation(synth_folder)
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{rig['id']}/calibration", files=[("files", (name, content, "text/plain"))],
                         params=params)
    assert reply.status_code == 422, reply.text
    assert detail in json.dumps(reply.json()["detail"]), reply.json()


def test_a_calibration_that_drops_a_camera_with_images_is_refused(api, synth_folder):
    from tests.server.rigdata import upload_frames

    rig = create_rig(api, "dome")
    upload_calibration(api, rig["id"], synth_folder)
    upload_frames(api, rig["id"], synth_folder, ["cam00", "cam03"], [0])
    data = rig_json(synth_folder)
    data["cameras"] = data["cameras"][:3]
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{rig['id']}/calibration",
                         files=[("files", ("rig.json", json.dumps(data).encode(), "application/json"))])
    assert (reply.status_code, reply.json()["detail"]) == (
        422, "calibration: camera 'cam03' has 1 image(s) in the rig and is not in the new calibration; "
             "delete its frames first")


def test_renaming_onto_a_taken_name_answers_409(api):
    create_rig(api, "dome")
    other = create_rig(api, "ring")
    with unchanged(api.services):
        reply = api.patch(f"/api/rigs/{other['id']}", json={"name": "dome"})
    assert (reply.status_code, reply.json()) == (409, {"detail": "name: a rig named 'dome' exists"})


def test_deleting_a_loaded_rig_removes_its_manifests_and_their_rows(api, synth_folder):
    from sqlalchemy import func, select

    from crossview.server.store.models import Camera, Image, Mask, RigManifest
    from tests.server.rigdata import loaded_rig

    rig = loaded_rig(api, synth_folder)
    keep = create_rig(api, "other")
    assert api.delete(f"/api/rigs/{rig['id']}").status_code == 204
    with api.services.db.read() as s:
        counts = {m.__tablename__: s.scalar(select(func.count()).select_from(m)) for m in (Camera, Image, Mask)}
        manifests = s.execute(select(RigManifest.rig_id)).scalars().all()
    assert counts == {"cameras": 0, "images": 0, "masks": 0}
    assert manifests == [keep["id"]]
