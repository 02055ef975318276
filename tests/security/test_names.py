"""Issue 20, point 2: a camera name is a path. Names are identifiers, never paths
(docs/security/names.md): each hostile name or file is sent to a real server (uvicorn on loopback,
on SQLite and on Postgres; one case through a ``crossview serve`` process) and must be refused
with a 422 naming the field, the store left exactly as it was (every row, every blob file).
Where files are written (the worker's rig folders, ``crossview predict``, ``crossview pull``),
a name that is a path is refused before anything is written outside the folder.

The rule's text is spelled out here, not imported: the test is the specification.
"""
from __future__ import annotations

import copy
import io
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.server.rigdata import (create_rig, files_of, image_path, loaded_rig, mask_path, rig_json,
                                  upload_calibration, upload_frames)
from tests.server.snapshot import store_snapshot, unchanged

RULE = "a name is 1 to 100 letters, digits, '.', '_' or '-', starts with a letter or digit and has no '..'"
CAMS = ["cam00", "cam01", "cam02", "cam03"]
ESCAPE = "../../../../../../var/escaped"  # the issue's name

HOSTILE = [  # (name, why it is not a name)
    (ESCAPE, "it contains '/'"),
    ("cam\\00", "it contains '\\\\'"),
    ("..", "it starts with '.'"),
    (".hidden", "it starts with '.'"),
    ("a..b", "it contains '..'"),
    ("cam\x00", "it contains '\\x00'"),
    ("cam00\n", "it contains '\\n'"),
    ("cam 00", "it contains ' '"),
    ("kamera-\u00fc", "it contains '\u00fc'"),
    ("-cam", "it starts with '-'"),
    ("", "it is empty"),
    ("c" * 101, "it is 101 characters long"),
]


def not_a_name(value: str, problem: str) -> str:
    return f"{value!r} is not a name ({problem}); {RULE}"


def shown(value: str) -> str:
    """How a message shows a name: whole, or its first 32 characters when it is over 64."""
    return value if len(value) <= 64 else value[:32] + "..."


def rig_json_bytes(folder: Path, camera: str, rig_name: str | None = None) -> bytes:
    data = rig_json(folder)
    data["cameras"][0]["name"] = camera
    if rig_name is not None:
        data["name"] = rig_name
    return json.dumps(data).encode()


@pytest.fixture
def calibrated(api, synth_folder):
    rig = create_rig(api, "dome")
    upload_calibration(api, rig["id"], synth_folder)
    return rig["id"]


# ------------------------------------------------------------------------------ calibration
@pytest.mark.parametrize("name, problem", HOSTILE, ids=[repr(n)[:20] for n, _ in HOSTILE])
def test_a_calibration_whose_camera_name_is_not_a_name_is_refused(api, synth_folder, name, problem):
    rig = create_rig(api, "dome")
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{rig['id']}/calibration",
                         files=[("files", ("rig.json", rig_json_bytes(synth_folder, name), "application/json"))])
    assert (reply.status_code, reply.json()["detail"]) == (
        422, f"camera {shown(name)!r} in rig.json: field 'name': not a name ({problem}); {RULE}")


def test_the_issues_escaping_camera_is_refused_by_a_crossview_serve_process(settings, synth_folder):
    """The issue's case as it was found: a real ``crossview serve``, rig.json with the escaping camera,
    then frames for it. Both refused; the store (read by a second process) is as it was."""
    import httpx

    from crossview.server.services.container import Services
    from tests.server.conftest import serve_process

    with serve_process(settings) as url:
        with httpx.Client(base_url=url, timeout=60) as http:
            assert http.post("/api/rigs", json={"name": "dome"}).status_code == 201
            services = Services.open(settings)
            try:
                before = store_snapshot(services)
                calibration = http.post("/api/rigs/dome/calibration", files=[
                    ("files", ("rig.json", rig_json_bytes(synth_folder, ESCAPE), "application/json"))])
                frames = http.post("/api/rigs/dome/frames", data={"camera": [ESCAPE], "frame": ["0"]},
                                   files=files_of([image_path(synth_folder, "cam00", 0)]))
                assert store_snapshot(services) == before
            finally:
                services.close()
    assert (calibration.status_code, calibration.json()["detail"]) == (
        422, f"camera {ESCAPE!r} in rig.json: field 'name': not a name (it contains '/'); {RULE}")
    assert (frames.status_code, frames.json()["detail"]) == (
        422, f"camera[0]: {not_a_name(ESCAPE, 'it contains ' + repr('/'))}")


def _colmap_files(folder: Path, image_name: str) -> list:
    from crossview.formats.colmap import write_colmap_text
    from crossview.formats.rig_folder import RigFolder

    out = folder.parent / f"colmap-{abs(hash(image_name))}"
    model = write_colmap_text(RigFolder.open(folder).rig, out)
    images = (model / "images.txt").read_text().replace(" cam00.png", f" {image_name}", 1)
    return [("files", ("cameras.txt", (model / "cameras.txt").read_bytes(), "text/plain")),
            ("files", ("images.txt", images.encode(), "text/plain"))]


def _nerfstudio_file(folder: Path, file_path: str) -> list:
    from crossview.formats.nerfstudio import write_nerfstudio
    from crossview.formats.rig_folder import RigFolder

    out = folder.parent / f"nerf-{abs(hash(file_path))}" / "transforms.json"
    write_nerfstudio(RigFolder.open(folder).rig.cameras, out)
    data = json.loads(out.read_text())
    data["frames"][0]["file_path"] = file_path
    return [("files", ("transforms.json", json.dumps(data).encode(), "application/json"))]


def _panoptic_file(folder: Path, name: str) -> list:
    from crossview.formats.panoptic import write_panoptic
    from crossview.formats.rig_folder import RigFolder

    out = folder.parent / f"panoptic-{abs(hash(name))}" / "calibration_x.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    write_panoptic(RigFolder.open(folder).rig.cameras, out)
    data = json.loads(out.read_text())
    data["cameras"][0]["name"] = name
    return [("files", ("calibration_x.json", json.dumps(data).encode(), "application/json"))]


@pytest.mark.parametrize("fmt, make, camera, source", [
    ("colmap", lambda f: _colmap_files(f, "../../../../escaped.png"), "../../../../escaped", "images.txt"),
    ("nerfstudio", lambda f: _nerfstudio_file(f, "images/a..b.png"), "a..b", "transforms.json"),
    ("panoptic", lambda f: _panoptic_file(f, "00_00/../x"), "00_00/../x", "calibration_x.json"),
])
def test_every_calibration_format_refuses_a_camera_name_that_is_a_path(api, synth_folder, fmt, make, camera,
                                                                      source):
    rig = create_rig(api, "dome")
    problem = "it contains '..'" if "/" not in camera else "it contains '/'"
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{rig['id']}/calibration", files=make(synth_folder))
    assert (reply.status_code, reply.json()["detail"]) == (
        422, f"camera {camera!r} in {source}: field 'name': not a name ({problem}); {RULE}")


def test_a_rig_json_whose_rig_name_is_not_a_name_is_refused(api, synth_folder):
    rig = create_rig(api, "dome")
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{rig['id']}/calibration", files=[
            ("files", ("rig.json", rig_json_bytes(synth_folder, "cam00", rig_name="../dome"), "application/json"))])
    assert (reply.status_code, reply.json()["detail"]) == (
        422, f"calibration in rig.json: field 'name': not a name (it contains '/'); {RULE}")


def test_a_camera_stored_before_names_were_checked_answers_409_naming_it(api, synth_folder):
    """A database written by an older server may hold such a name: its manifest is refused (409, the
    camera named), never served to a worker, and the rest of the API goes on answering."""
    from sqlalchemy import update

    from crossview.server.store.models import Camera as CameraRow

    rig = create_rig(api, "dome")
    upload_calibration(api, rig["id"], synth_folder)
    with api.services.db.write() as session:
        session.execute(update(CameraRow).where(CameraRow.name == "cam00").values(name=ESCAPE))
    manifest = api.get("/api/rigs/dome/manifest")
    digest = api.get("/api/rigs/dome").json()["manifest"]["hash"]
    assert (manifest.status_code, manifest.json()["detail"]) == (
        409, f"camera {ESCAPE!r} of this manifest was stored before camera names were checked and is refused "
             f"now: field 'name': not a name (it contains '/'); {RULE}")
    assert api.get(f"/api/manifests/{digest}").status_code == 409
    assert api.get("/api/rigs").status_code == 200 and api.get("/api/health").status_code == 200


# ------------------------------------------------------------------------------ rig, worker, metric names
@pytest.mark.parametrize("name, problem", [("a..b", "it contains '..'"), ("dome\n", "it contains '\\n'")])
def test_a_rig_name_that_is_not_a_name_is_refused(api, name, problem):
    create_rig(api, "dome")
    with unchanged(api.services):
        created = api.post("/api/rigs", json={"name": name})
        renamed = api.patch("/api/rigs/dome", json={"name": name})
    for reply in (created, renamed):
        assert reply.status_code == 422
        assert [(e["loc"], e["msg"]) for e in reply.json()["detail"]] == [
            (["body", "name"], f"Value error, {not_a_name(name, problem)}")]


@pytest.mark.parametrize("name, problem", [("../w", "it contains '/'"), ("w\x00", "it contains '\\x00'"),
                                           ("host:1234", "it contains ':'")])
def test_a_worker_name_that_is_not_a_name_is_refused(api, name, problem):
    with unchanged(api.services):
        reply = api.post("/api/worker/register", json={"name": name, "host": "h"})
    assert reply.status_code == 422
    assert [(e["loc"], e["msg"]) for e in reply.json()["detail"]] == [
        (["body", "name"], f"Value error, {not_a_name(name, problem)}")]


@pytest.mark.parametrize("name, part, problem", [
    ("../x", "..", "it starts with '.'"),
    ("loss//total", "", "it is empty"),
    ("/loss", "", "it is empty"),
    ("loss/", "", "it is empty"),
    ("loss/t\u00f6tal", "t\u00f6tal", "it contains '\u00f6'"),
])
def test_a_metric_name_that_is_not_names_joined_by_slashes_is_refused(api, name, part, problem):
    from tests.server.test_worker_api import claim, queue_runs, register

    run = queue_runs(api.services, 1)[0]
    worker = register(api)
    held = claim(api, worker)
    good = {"name": "loss/total", "iteration": 1, "value": 1.0}
    with unchanged(api.services):
        reply = api.post(f"/api/worker/runs/{run}/metrics", json={
            "worker": worker, "attempt": held["attempt"],
            "points": [good, {"name": name, "iteration": 1, "value": 1.0}]})
    assert reply.status_code == 422
    assert [(e["loc"], e["msg"]) for e in reply.json()["detail"]] == [
        (["body", "points", 1, "name"],
         f"Value error, {name!r} is not a metric name: {part!r} is not a name ({problem}); a metric name is names "
         f"joined by '/', at most 100 characters; {RULE}")]
    ok = api.post(f"/api/worker/runs/{run}/metrics", json={"worker": worker, "attempt": held["attempt"],
                                                            "points": [good, {**good, "name": "metric/iou"}]})
    assert (ok.status_code, ok.json()) == (200, {"received": 2, "stored": 2})


# ------------------------------------------------------------------------------ frames and masks
@pytest.mark.parametrize("camera, frame, detail", [
    ("../cam00", 0, f"camera[0]: {not_a_name('../cam00', 'it contains ' + repr('/'))}"),
    ("cam00/..", 0, f"camera[0]: {not_a_name('cam00/..', 'it contains ' + repr('/'))}"),
    ("cam00", 2**31, "frame[0]: a frame index is <= 2147483647, got 2147483648"),
    ("cam00", 2**63, "frame[0]: a frame index is <= 2147483647, got 9223372036854775808"),
])
def test_frames_for_a_name_that_is_not_a_name_are_refused(api, synth_folder, calibrated, camera, frame, detail):
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{calibrated}/frames", data={"camera": [camera], "frame": [str(frame)]},
                         files=files_of([image_path(synth_folder, "cam00", 0)]))
    assert (reply.status_code, reply.json()["detail"]) == (422, detail)


def test_videos_for_a_camera_that_is_not_a_name_are_refused_before_the_file_is_read(api, calibrated):
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{calibrated}/videos", data={"camera": ["cam00", "cam00/../../x"]},
                         files=[("files", ("a.avi", b"not a video", "video/x-msvideo")),
                                ("files", ("b.avi", b"not a video", "video/x-msvideo"))])
    assert (reply.status_code, reply.json()["detail"]) == (
        422, f"camera[1]: {not_a_name('cam00/../../x', 'it contains ' + repr('/'))}")


@pytest.mark.parametrize("camera, frame, detail", [
    ("../cam00", 0, f"camera[0]: {not_a_name('../cam00', 'it contains ' + repr('/'))}"),
    ("cam00", 2**40, "frame[0]: a frame index is <= 2147483647, got 1099511627776"),
])
def test_png_masks_for_a_name_that_is_not_a_name_are_refused(api, synth_folder, calibrated, camera, frame, detail):
    upload_frames(api, calibrated, synth_folder, CAMS, [0])
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{calibrated}/masks", data={"camera": [camera], "frame": [str(frame)]},
                         files=files_of([mask_path(synth_folder, "cam00", 0)]))
    assert (reply.status_code, reply.json()["detail"]) == (422, detail)


@pytest.mark.parametrize("file_name, detail", [
    ("task/cam 00/000000.png", f"file_name 'task/cam 00/000000.png': camera {not_a_name('cam 00', 'it contains ' + repr(' '))}"),
    ("task/.cam00/000000.png", f"file_name 'task/.cam00/000000.png': camera {not_a_name('.cam00', 'it starts with ' + repr('.'))}"),
    ("cam00/" + "1" * 5000 + ".png", f"file_name {shown('cam00/' + '1' * 5000 + '.png')!r}: frame "
                                     f"{shown('1' * 5000)!r} is not a frame name (1 to 10 digits, at most 2147483647)"),
    ("cam00/\u0661.png", "file_name 'cam00/\u0661.png': frame '\u0661' is not a frame name (1 to 10 digits, at most "
                         "2147483647)"),
    ("cam00/000000.png\n", "file_name 'cam00/000000.png\\n' is not <camera>/<frame>.<ext>"),
    ("../../etc/passwd", "file_name '../../etc/passwd' is not <camera>/<frame>.<ext>"),
])
def test_coco_file_names_that_hold_no_names_are_refused(api, synth_folder, calibrated, file_name, detail):
    upload_frames(api, calibrated, synth_folder, CAMS, [0])
    coco = {"images": [{"id": 1, "file_name": file_name, "width": 64, "height": 48}],
            "annotations": [{"id": 1, "image_id": 1, "segmentation": {"size": [48, 64], "counts": [3072]}}]}
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{calibrated}/masks",
                         files=[("files", ("a.json", json.dumps(coco).encode(), "application/json"))])
    assert (reply.status_code, reply.json()["detail"]) == (422, f"files[0] (a.json): images[0]: {detail}")


# ------------------------------------------------------------------------------ image bytes
def _blob_files(services) -> dict:
    return store_snapshot(services)["blob_files"]


def test_a_png_with_bytes_after_its_end_is_stored_as_its_pixels_only(api, synth_folder, calibrated):
    """Re-encoded: the stored file is the PNG the server encodes from the decoded pixels, whatever
    the upload carried (an appended megabyte of text, a text chunk)."""
    original = image_path(synth_folder, "cam00", 0).read_bytes()
    payload = b"<html><script>alert(1)</script></html>" + b"A" * (1 << 20)
    text_chunk = _png_chunk(b"tEXt", b"Comment\x00" + b"B" * 1000)
    with_text = original[:33] + text_chunk + original[33:]  # after IHDR (8 + 25 bytes)
    before = set(_blob_files(api.services))
    reply = api.post(f"/api/rigs/{calibrated}/frames", data={"camera": ["cam00", "cam01"], "frame": ["0", "0"]},
                     files=[("files", ("a.png", original + payload, "image/png")),
                            ("files", ("b.png", with_text, "image/png"))])
    assert reply.status_code == 200, reply.text
    images = {i["camera"]: i for i in api.get(f"/api/rigs/{calibrated}/frames").json()[0]["images"]}
    for camera, uploaded in (("cam00", original + payload), ("cam01", with_text)):
        served = api.get(images[camera]["url"]).content
        assert b"alert" not in served and b"AAAA" not in served and b"BBBB" not in served
        assert served.endswith(_png_chunk(b"IEND", b""))
        pixels = cv2.imdecode(np.frombuffer(uploaded, np.uint8), cv2.IMREAD_COLOR)
        assert np.array_equal(cv2.imdecode(np.frombuffer(served, np.uint8), cv2.IMREAD_COLOR), pixels)
        assert served == cv2.imencode(".png", pixels)[1].tobytes()
    new = set(_blob_files(api.services)) - before
    assert all(p.stat().st_size < 100_000 for p in (Path(api.services.blobs.root) / n for n in new))


def test_a_jpeg_is_stored_up_to_its_end_of_image_and_a_truncated_one_is_refused(api, synth_folder, calibrated):
    """Kept as uploaded (re-encoding a JPEG loses pixels) but cut where the format ends: bytes after
    the end-of-image marker (an appended page, a phone's motion-photo video) are not stored."""
    pixels = cv2.imread(str(image_path(synth_folder, "cam00", 0)), cv2.IMREAD_COLOR)
    jpeg = cv2.imencode(".jpg", pixels, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
    reply = api.post(f"/api/rigs/{calibrated}/frames", data={"camera": ["cam00"], "frame": ["0"]},
                     files=[("files", ("a.jpg", jpeg + b"\xff\xd9<html>" + b"A" * 100_000, "image/jpeg"))])
    assert reply.status_code == 200, reply.text
    image = api.get(f"/api/rigs/{calibrated}/frames").json()[0]["images"][0]
    served = api.get(image["url"])
    assert (served.headers["content-type"], served.content) == ("image/jpeg", jpeg)
    for name, data, problem in [("cut.jpg", jpeg[: len(jpeg) - 40], "truncated JPEG (no end-of-image marker)"),
                                ("none.jpg", jpeg[:-2], "truncated JPEG (no end-of-image marker)")]:
        with unchanged(api.services):
            refused = api.post(f"/api/rigs/{calibrated}/frames", data={"camera": ["cam01"], "frame": ["0"]},
                               files=[("files", (name, data, "image/jpeg"))])
        assert (refused.status_code, refused.json()["detail"]) == (422, f"files[0] ({name}): {problem}")


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    import struct
    import zlib

    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


# ------------------------------------------------------------------------------ where files are written
@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)  # the cache is the worker's, not the store's
@pytest.mark.parametrize("field, value, problem", [
    ("camera", "../../../../escaped", "'../../../../escaped' is not a name (it contains '/')"),
    ("camera", "..", "'..' is not a name (it starts with '.')"),
    ("frame", -1, "a frame index is >= 0, got -1"),
    ("frame", 10**12, "a frame index is <= 2147483647, got 1000000000000"),
    ("hash", "../../../../escaped", "manifest: hash '../../../../escaped' is not a sha256"),
])
def test_the_worker_cache_refuses_a_manifest_whose_names_are_paths(api, synth_folder, tmp_path, field, value,
                                                                  problem):
    """A manifest as a server that let such a name in would send it (a real server's manifest and
    blobs, one name changed): nothing is written outside the cache, no half-made folder is left."""
    from crossview.worker.cache import BlobCache
    from crossview.worker.client import ServerClient

    loaded_rig(api, synth_folder)
    manifest = copy.deepcopy(api.get("/api/rigs/dome/manifest").json())
    if field == "camera":
        for entry in [manifest["cameras"][0]] + [i for i in manifest["images"] + manifest["masks"]
                                                 if i["camera"] == "cam00"]:
            entry["name" if "K" in entry else "camera"] = value
    elif field == "frame":
        manifest["images"][0]["frame"] = value
    else:
        manifest["hash"] = value  # the worker names the folder after it: rigs/<hash>
    cache = BlobCache(tmp_path / "cache")
    out = tmp_path / "cache" / "rigs" / manifest["hash"]
    with pytest.raises(ValueError) as refused:
        cache.materialize(ServerClient(api.server.url), manifest, out)
    assert problem in str(refused.value)
    assert not (tmp_path / "escaped").exists()  # where "../../../../escaped" leads from the folder's images/
    assert not out.exists() and not (tmp_path / "cache" / "rigs").exists()


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_the_worker_cache_places_files_only_under_its_folder_even_past_the_manifest_check(api, synth_folder,
                                                                                       tmp_path, monkeypatch):
    """Defence in depth: with the manifest check switched off, the write itself (view_path: the
    rule, then the path resolved under the folder) still refuses."""
    import crossview.worker.cache
    from crossview.names import InvalidName
    from crossview.worker.cache import BlobCache
    from crossview.worker.client import ServerClient

    monkeypatch.setattr(crossview.worker.cache, "_check_names", lambda manifest: None)
    loaded_rig(api, synth_folder)
    manifest = copy.deepcopy(api.get("/api/rigs/dome/manifest").json())
    manifest["images"][0]["camera"] = "../../../../escaped"
    cache = BlobCache(tmp_path / "cache")
    with pytest.raises(InvalidName, match=r"^camera: '../../../../escaped' is not a name \(it contains '/'\)"):
        cache.materialize(ServerClient(api.server.url), manifest, tmp_path / "cache" / "rigs" / manifest["hash"])
    assert not (tmp_path / "escaped").exists() and list((tmp_path / "cache" / "rigs").iterdir()) == []


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_a_workers_default_name_is_a_name_the_server_takes(api):
    from crossview.names import is_name
    from crossview.worker.cli import default_worker_name

    name = default_worker_name()
    assert is_name(name) and name.endswith(f"-{os.getpid()}")
    assert api.post("/api/worker/register", json={"name": name}).status_code == 201


def test_crossview_push_refuses_a_rig_folder_whose_camera_is_a_path_before_any_request(synth_folder, tmp_path):
    """push reads images/<camera>/: a camera '../../escaped' would upload files from beside the folder."""
    rig = _hostile_rig_folder(synth_folder, tmp_path, "../../escaped")
    done = subprocess.run([sys.executable, "-m", "crossview.cli", "push", str(rig), "--server", "http://127.0.0.1:9"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 1  # bad data: a failure (2 is a usage error)
    assert done.stderr.strip().splitlines()[-1] == (
        f"crossview push: error: camera '../../escaped' in {rig / 'rig.json'}: field 'name': not a name "
        f"(it contains '/'); {RULE}")  # not "cannot reach": no request was made


def _hostile_rig_folder(synth_folder: Path, root: Path, camera: str) -> Path:
    """The synthetic rig with cam00 renamed ``camera``, its images where that name leads from images/."""
    import shutil

    rig = root / "rig"
    shutil.copytree(synth_folder, rig)
    data = rig_json(rig)
    data["cameras"][0]["name"] = camera
    (rig / "rig.json").write_text(json.dumps(data))
    shutil.move(rig / "images" / "cam00", root / "escaped")  # images/../../escaped is root/escaped
    return rig


def test_crossview_predict_refuses_a_rig_folder_whose_camera_is_a_path(synth_folder, tmp_path):
    """``crossview predict`` writes masks/<camera>/<frame>.png: a camera '../../escaped' wrote beside --out."""
    import torch

    from crossview.model import build_model
    from crossview.train.checkpoint import save_checkpoint

    rig = _hostile_rig_folder(synth_folder, tmp_path, "../../escaped")
    model = build_model("deeplab", "tiny")
    checkpoint = save_checkpoint(tmp_path / "ckpt.pt", model=model, optimizer=torch.optim.SGD(model.parameters(), 0.1),
                                 spec={"input_size": 32, "crop_margin": 0.1}, iteration=1)
    out = tmp_path / "outs" / "out"
    done = subprocess.run([sys.executable, "-m", "crossview.cli", "predict", str(checkpoint), "--rig", str(rig),
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stderr  # bad data: a failure (2 is a usage error)
    assert done.stderr.strip().splitlines()[-1] == (
        f"crossview predict: error: camera '../../escaped' in {rig / 'rig.json'}: field 'name': not a name "
        f"(it contains '/'); {RULE}")
    assert not (tmp_path / "outs").exists()


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)  # pull is a client; the server is tested on both
@pytest.mark.parametrize("member, problem", [
    ("masks/../../../escaped.png", "'masks/../../../escaped.png' is not predictions.json nor masks/<camera>/<frame>.png"),
    ("/tmp/escaped.png", "'/tmp/escaped.png' is not predictions.json nor masks/<camera>/<frame>.png"),
    ("masks/cam 00/000000.png", f"'masks/cam 00/000000.png': camera {not_a_name('cam 00', 'it contains ' + repr(' '))}"),
    ("run.sh", "'run.sh' is not predictions.json nor masks/<camera>/<frame>.png"),
])
def test_crossview_pull_refuses_predictions_whose_members_are_not_the_layout(api, tmp_path, member, problem):
    """A worker uploads the predictions zip; ``crossview pull`` unpacks it on a user's machine."""
    from tests.server.test_worker_api import claim, queue_runs, register

    run = queue_runs(api.services, 1)[0]
    worker = register(api)
    held = claim(api, worker)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("predictions.json", json.dumps({"images": [], "annotations": []}))
        archive.writestr("masks/cam00/000000.png", b"png")
        archive.writestr(member, b"#!/bin/sh\n")
    lease = {"worker": worker, "attempt": held["attempt"]}
    stored = api.put(f"/api/worker/runs/{run}/predictions", params=lease, content=buffer.getvalue(),
                     headers={"Content-Type": "application/zip"})
    assert stored.status_code == 200, stored.text
    finished = api.post(f"/api/worker/runs/{run}/result", json={
        **lease, "state": "succeeded", "result": {"metrics": {}, "predictions_sha256": stored.json()["sha256"]}})
    assert finished.status_code == 200, finished.text
    out = tmp_path / "pulled" / "run"
    done = subprocess.run([sys.executable, "-m", "crossview.cli", "pull", str(run), "--server", api.server.url,
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stderr  # bad data: a failure (2 is a usage error)
    assert done.stderr.strip().splitlines()[-1] == f"crossview pull: error: predictions.zip: {problem}"
    assert sorted(p.name for p in (tmp_path / "pulled").iterdir()) == ["run"]
    assert not (out / "predictions").exists() and not list(out.glob(".predictions-*"))
    assert not Path("/tmp/escaped.png").exists()
