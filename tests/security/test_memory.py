"""Issue 20, point 3: memory grows with what a request carries, never with what it claims
(docs/security/memory.md).

A real ``crossview serve`` process per backend serves the module (``--workers 0``, a per-request
limit of 32 MiB: ``CROSSVIEW_MAX_UPLOAD_BYTES``). Each test warms the payload's path with a
benign request (so the modules it needs are imported already), then sends the hostile payload
and reads how much the process's peak resident memory grew over that one request: ``VmHWM`` of
``/proc/<pid>/status`` after it, minus ``VmHWM`` just before it, once writing ``5`` to
``/proc/<pid>/clear_refs`` has reset the peak to the current RSS (Linux >= 4.0). Memory an earlier
request freed and the allocator kept can be reused unseen; what the fixed paths leave is a few
MiB, far below what the bound catches (the numbers before the fix were measured one payload per
fresh process: docs/security/memory.md).

The bound is issue 20's: less than 2x the per-request limit. A body that is streamed to a
spool file (worker uploads), or answered before it is read, must also stay under a quarter of
the limit: it is never held whole. Every refused request is asserted by its exact status and
detail, and leaves the store (every row, every blob file, blobs/.tmp included) as it was.

The ingest tests run on SQLite only: their memory path (multipart spool, header checks,
decoding) is the same on both backends, which differ only in the SQL of the manifest read and
of the commit (tests/server/test_frames_masks_api.py runs those on both). The worker upload
tests run on both: the lease is read before the body, and that read is backend SQL.
"""
from __future__ import annotations

import hashlib
import io
import itertools
import json
import os
import zipfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import httpx
import numpy as np
import psutil
import pytest

from tests.server.conftest import serve_process
from tests.server.rigdata import files_of, loaded_rig, rig_json
from tests.server.snapshot import store_snapshot
from tests.server.test_worker_api import claim, queue_runs, register

MiB = 1024 * 1024
LIMIT = 32 * MiB                       # CROSSVIEW_MAX_UPLOAD_BYTES of the servers under test
BOUND = 2 * LIMIT                      # issue 20: peak RSS grows by less than this
SPOOLED = LIMIT // 4                   # a streamed body: never held whole
ZIP_BYTES = 4 * LIMIT                  # CROSSVIEW_MAX_ZIP_BYTES of the servers under test
ZIP_ENTRIES = 1000                     # CROSSVIEW_MAX_ZIP_ENTRIES of the servers under test
SERVER_ENV = {"CROSSVIEW_LEASE_SECONDS": "3600",  # no lease of a test lapses while the module runs
              "CROSSVIEW_MAX_UPLOAD_BYTES": str(LIMIT), "CROSSVIEW_MAX_ZIP_BYTES": str(ZIP_BYTES),
              "CROSSVIEW_MAX_ZIP_ENTRIES": str(ZIP_ENTRIES), "CROSSVIEW_MAX_COCO_PARSE_BYTES": str(LIMIT)}
CAMS = ["cam00", "cam01", "cam02", "cam03"]
# The ingest tests run on SQLite only (the module's docstring says why).
SQLITE_ONLY = pytest.mark.parametrize("server", ["sqlite"], indirect=True)
RIGS = itertools.count()  # rig names, unique on the module's servers


def _status_bytes(pid: int, key: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024
    raise AssertionError(f"no {key} in /proc/{pid}/status")


@dataclass
class Growth:
    what: str
    bytes: int = 0

    @property
    def mib(self) -> float:
        return self.bytes / MiB


@dataclass
class Served:
    """A ``crossview serve`` process: its URL, pid, a client, and the store opened beside it."""

    url: str
    pid: int
    client: httpx.Client
    services: object

    @contextmanager
    def peak(self, what: str):
        """The growth of the server's peak RSS over the block (VmHWM, reset at its start)."""
        Path(f"/proc/{self.pid}/clear_refs").write_text("5")
        base = _status_bytes(self.pid, "VmHWM")
        growth = Growth(what)
        yield growth
        growth.bytes = _status_bytes(self.pid, "VmHWM") - base
        print(f"\n[memory] {what}: peak RSS +{growth.mib:.1f} MiB (limit {LIMIT // MiB} MiB)")

    @contextmanager
    def refused(self, what: str):
        """``peak`` over a request that must leave the store as it found it."""
        before = store_snapshot(self.services)
        with self.peak(what) as growth:
            yield growth
        after = store_snapshot(self.services)
        for table in before["tables"]:
            assert after["tables"][table] == before["tables"][table], f"{what}: table {table} changed"
        assert after["blob_files"] == before["blob_files"], f"{what}: blob files changed"

    def __getattr__(self, name):  # get, post, put ... of the client
        return getattr(self.client, name)


def _server_pid(url: str) -> int:
    port = url.rsplit(":", 1)[1]
    for child in psutil.Process().children():
        if "serve" in child.cmdline() and port in child.cmdline():
            return child.pid
    raise AssertionError(f"no crossview serve child on port {port}")


@contextmanager
def _served(data_dir: Path, database_url: str):
    from crossview.server.core.settings import Settings
    from crossview.server.services.container import Services

    settings = Settings(data_dir=data_dir, database_url=database_url)
    with serve_process(settings, "--workers", "0", "--log-level", "warning", env=SERVER_ENV) as url:
        services = Services.open(settings)
        client = httpx.Client(base_url=url, timeout=300)
        try:
            yield Served(url, _server_pid(url), client, services)
        finally:
            client.close()
            services.close()


# The servers below are module-scoped but reached through getfixturevalue (``server``), which
# tests/conftest.py cannot see: the module is one xdist group by hand, so one worker starts them.
pytestmark = pytest.mark.xdist_group("tests/security/test_memory.py")


@pytest.fixture(scope="module")
def sqlite_server(tmp_path_factory):
    folder = tmp_path_factory.mktemp("memory-sqlite")
    with _served(folder / "data", f"sqlite:///{folder / 'crossview.db'}") as served:
        yield served


@pytest.fixture(scope="module")
def postgres_server(tmp_path_factory, postgres_admin_url):
    from tests.server import postgres

    with postgres.fresh_database(postgres_admin_url) as url:
        with _served(tmp_path_factory.mktemp("memory-postgres") / "data", url) as served:
            yield served


@pytest.fixture(params=["sqlite", "postgres"])
def server(request):
    """One server per backend for the whole module (each payload's peak is reset before it)."""
    return request.getfixturevalue(f"{request.param}_server")


# ------------------------------------------------------------------------------ payloads
def full_png(width: int, height: int) -> bytes:
    """A white grayscale PNG: 6000x6000 is 36 MB of pixels in 48 KB."""
    ok, buf = cv2.imencode(".png", np.full((height, width), 255, np.uint8), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    assert ok
    return buf.tobytes()


def coco_full_cover(pairs: list[tuple[str, int]], width: int, height: int) -> bytes:
    """COCO JSON of one image per (camera, frame), each with one RLE covering all of it."""
    images = [{"id": k + 1, "file_name": f"{cam}/{frame:06d}.png", "width": width, "height": height}
              for k, (cam, frame) in enumerate(pairs)]
    annotations = [{"id": k + 1, "image_id": k + 1, "category_id": 1, "iscrowd": 1,
                    "segmentation": {"size": [height, width], "counts": [0, width * height]}}
                   for k in range(len(pairs))]
    return json.dumps({"images": images, "annotations": annotations}).encode()


def mask_parts(png: bytes, pairs: list[tuple[str, int]]):
    files = [("files", (f"m{k}.png", png, "image/png")) for k in range(len(pairs))]
    return files, {"camera": [c for c, _ in pairs], "frame": [str(f) for _, f in pairs]}


@pytest.fixture
def small_rig(server, synth_folder):
    """The synthetic 4-camera 64x48 rig with its frames and masks: the upload paths are warm."""
    rig = loaded_rig(server, synth_folder, name=f"small{next(RIGS)}")
    warm = server.post(f"/api/rigs/{rig['id']}/masks", files=[("files", (
        "warm.json", coco_full_cover([("cam00", 0)], 64, 48), "application/json"))])
    assert warm.status_code == 200, warm.text
    return rig["id"]


BIG = 40  # the big rig: the synthetic rig's cameras at 40x their size, 2560x1920 (4.9 Mpx)


@pytest.fixture
def big_rig(server, synth_folder, tmp_path):
    """A rig of four 2560x1920 cameras with 8 frames of plain gray images: 32 views a mask fits."""
    doc = rig_json(synth_folder)
    for cam in doc["cameras"]:
        cam["width"], cam["height"] = cam["width"] * BIG, cam["height"] * BIG
        cam["K"] = [[v * BIG for v in row] for row in cam["K"][:2]] + [cam["K"][2]]
    (tmp_path / "rig.json").write_text(json.dumps(doc))
    rig = server.post("/api/rigs", json={"name": f"big{next(RIGS)}"}).json()["id"]
    assert server.post(f"/api/rigs/{rig}/calibration", files=files_of([tmp_path / "rig.json"])).status_code == 200
    gray = cv2.imencode(".png", np.full((48 * BIG, 64 * BIG, 3), 90, np.uint8))[1].tobytes()
    pairs = [(c, f) for f in range(8) for c in CAMS]
    reply = server.post(f"/api/rigs/{rig}/frames", files=[("files", (f"i{k}.png", gray, "image/png"))
                                                          for k in range(len(pairs))],
                        data={"camera": [c for c, _ in pairs], "frame": [str(f) for _, f in pairs]})
    assert reply.status_code == 200, reply.text
    warm_files, warm_fields = mask_parts(full_png(64 * BIG, 48 * BIG), pairs[:1])
    assert server.post(f"/api/rigs/{rig}/masks", files=warm_files, data=warm_fields).status_code == 200
    return rig, pairs


# ------------------------------------------------------------------------------ COCO
@SQLITE_ONLY
def test_coco_claiming_huge_images_is_refused_before_any_mask_is_allocated(server, small_rig):
    """Issue 20's 3 KB COCO: 20 images of 6000x6000, one full-cover RLE each, on a 64x48 rig."""
    pairs = [(c, f) for f in range(5) for c in CAMS]
    payload = coco_full_cover(pairs, 6000, 6000)
    assert len(payload) < 4096
    with server.refused("COCO, 20 images claiming 6000x6000") as growth:
        reply = server.post(f"/api/rigs/{small_rig}/masks",
                            files=[("files", ("coco.json", payload, "application/json"))])
    assert (reply.status_code, reply.json()["detail"]) == (
        422, "files[0] (coco.json): cam00/000000.png: mask is 6000x6000, the image of camera 'cam00' frame 0 "
             "is 64x48")
    assert growth.bytes < BOUND


@SQLITE_ONLY
def test_coco_masks_are_decoded_one_at_a_time(server, big_rig):
    """30 full-cover RLE masks that fit the big rig's images: one mask in memory at a time."""
    rig, pairs = big_rig
    payload = coco_full_cover(pairs[2:], 64 * BIG, 48 * BIG)
    with server.peak("COCO, 30 fitting 2560x1920 masks") as growth:
        reply = server.post(f"/api/rigs/{rig}/masks", files=[("files", ("coco.json", payload, "application/json"))])
    assert reply.status_code == 200, reply.text
    assert reply.json()["masks"] == 31
    assert growth.bytes < BOUND


@SQLITE_ONLY
def test_coco_json_that_would_parse_into_more_than_the_limit_is_refused_before_parsing(server, small_rig):
    """29 MiB of empty JSON objects parse into ~750 MB of Python dicts: counted, never parsed
    (10,000,001 objects x 232 + 2 arrays x 64 + 10,000,002 values x 48 + 2 x 30,000,032 bytes)."""
    payload = b'{"images": [' + b",".join([b"{}"] * 10_000_000) + b'], "annotations": []}'
    assert len(payload) < LIMIT
    with server.refused("COCO, 10 million empty objects") as growth:
        reply = server.post(f"/api/rigs/{small_rig}/masks",
                            files=[("files", ("coco.json", payload, "application/json"))])
    assert reply.status_code == 422
    assert reply.json()["detail"] == (
        f"files[0] (coco.json): parsing this JSON would take about 2727 MiB (10000001 objects, 2 arrays, "
        f"10000002 values), over the limit of {LIMIT} bytes (CROSSVIEW_MAX_COCO_PARSE_BYTES)")
    assert growth.bytes < BOUND


# ------------------------------------------------------------------------------ PNG masks and images
@SQLITE_ONLY
def test_png_masks_claiming_huge_sizes_are_refused_from_their_headers(server, small_rig):
    """Issue 20's 30 small PNG masks (48 KB here), each 6000x6000 once decoded, on a 64x48 rig."""
    png = full_png(6000, 6000)
    assert len(png) < 50_000
    files, fields = mask_parts(png, [("cam00", f) for f in range(30)])
    with server.refused("30 PNG masks claiming 6000x6000") as growth:
        reply = server.post(f"/api/rigs/{small_rig}/masks", files=files, data=fields)
    assert (reply.status_code, reply.json()["detail"]) == (
        422, "files[0] (m0.png): mask is 6000x6000, the image of camera 'cam00' frame 0 is 64x48")
    assert growth.bytes < BOUND


@SQLITE_ONLY
def test_png_masks_are_decoded_one_at_a_time(server, big_rig):
    """30 PNG masks that fit the big rig's images (2560x1920, 4.9 MB each decoded)."""
    rig, pairs = big_rig
    files, fields = mask_parts(full_png(64 * BIG, 48 * BIG), pairs[2:])
    with server.peak("30 fitting 2560x1920 PNG masks") as growth:
        reply = server.post(f"/api/rigs/{rig}/masks", files=files, data=fields)
    assert reply.status_code == 200, reply.text
    assert reply.json()["masks"] == 31
    assert growth.bytes < BOUND


@SQLITE_ONLY
def test_images_claiming_huge_sizes_are_refused_from_their_headers(server, small_rig):
    """30 PNG images of 48 KB, each 6000x6000 (108 MB as RGB) once decoded, on a 64x48 rig."""
    png = full_png(6000, 6000)
    pairs = [("cam00", f) for f in range(30)]
    files = [("files", (f"i{k}.png", png, "image/png")) for k in range(len(pairs))]
    with server.refused("30 PNG images claiming 6000x6000") as growth:
        reply = server.post(f"/api/rigs/{small_rig}/frames", files=files,
                            data={"camera": [c for c, _ in pairs], "frame": [str(f) for _, f in pairs]})
    assert (reply.status_code, reply.json()["detail"]) == (
        422, "files[0] (i0.png): image is 6000x6000, camera 'cam00' is calibrated at 64x48")
    assert growth.bytes < BOUND


# ------------------------------------------------------------------------------ videos
def _mp4(path: Path, frames: int, size=(64, 48)) -> bytes:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30, size)
    assert writer.isOpened()
    for k in range(frames):
        writer.write(np.full((size[1], size[0], 3), 100, np.uint8))
    writer.release()
    return path.read_bytes()


@SQLITE_ONLY
def test_videos_are_capped_in_frames(server, small_rig, tmp_path):
    """Issue 20's 34 KB mp4 of 2,000 frames: over CROSSVIEW_MAX_VIDEO_FRAMES (default 300)."""
    warm = server.post(f"/api/rigs/{small_rig}/videos", data={"camera": ["cam00"], "first_frame": "100"},
                       files=[("files", ("warm.mp4", _mp4(tmp_path / "warm.mp4", 3), "video/mp4"))])
    assert warm.status_code == 200, warm.text
    video = _mp4(tmp_path / "v.mp4", 2000)
    assert len(video) < 40_000
    files = [("files", ("v.mp4", video, "video/mp4"))]
    with server.refused("mp4 of 2,000 frames") as growth:
        reply = server.post(f"/api/rigs/{small_rig}/videos", files=files, data={"camera": ["cam01"]})
    assert (reply.status_code, reply.json()["detail"]) == (
        422, "files[0] (v.mp4): the video has more than 300 frames to keep (CROSSVIEW_MAX_VIDEO_FRAMES); "
             "choose them with max_frames, stride and offset")
    assert growth.bytes < BOUND
    with server.refused("mp4, max_frames over the cap"):
        over = server.post(f"/api/rigs/{small_rig}/videos", files=files, data={"camera": ["cam01"],
                                                                             "max_frames": "301"})
    assert (over.status_code, over.json()["detail"]) == (
        422, "max_frames: at most 300 frames per video (CROSSVIEW_MAX_VIDEO_FRAMES), got 301")
    some = server.post(f"/api/rigs/{small_rig}/videos", files=files,
                       data={"camera": ["cam01"], "max_frames": "5", "stride": "100"})
    assert (some.status_code, some.json()["change"]) == (200, "videos: 5 image(s) from 1 video(s)")


# ------------------------------------------------------------------------------ worker uploads
@pytest.fixture
def held(server):
    """A worker holding a run (attempt 1), its upload paths warm; cancelled after the test, so that
    no later test of the module's server claims it."""
    queue_runs(server.services, 1)
    worker = register(server)
    claimed = claim(server, worker)
    run, lease = claimed["run"], {"worker": worker, "attempt": claimed["attempt"]}
    assert lease["attempt"] == 1
    assert server.put(f"/api/worker/runs/{run}/checkpoint", content=b"warm",
                      params={**lease, "iteration": 1}).status_code == 200
    assert server.put(f"/api/worker/runs/{run}/recording/1", content=b"warm",
                      params={**lease, "offset": 0}).status_code == 200
    yield run, lease
    if server.services.runs.get(run).state == "running":
        server.services.runs.cancel(run)


def test_worker_uploads_refused_by_the_lease_are_answered_before_their_body_is_read(server, held):
    """Issue 20's checkpoint PUT to a run that does not exist (31 MiB, under the limit), and one
    from an attempt the worker no longer holds: answered before the body is stored."""
    run, lease = held
    body = os.urandom(LIMIT - MiB)
    missing = run + 1000
    assert server.put(f"/api/worker/runs/{missing}/checkpoint", content=b"warm",
                      params={**lease, "iteration": 2}).status_code == 404
    with server.refused("31 MiB checkpoint to a missing run") as growth:
        reply = server.put(f"/api/worker/runs/{missing}/checkpoint", content=body, params={**lease, "iteration": 2})
    assert (reply.status_code, reply.json()["detail"]) == (404, f"run {missing} not found")
    assert growth.bytes < SPOOLED
    stale = {**lease, "attempt": lease["attempt"] + 1}
    for path, params in (("checkpoint", {"iteration": 2}), ("recording/2", {"offset": 0}), ("predictions", {})):
        with server.refused(f"31 MiB {path} from an attempt not held") as growth:
            reply = server.put(f"/api/worker/runs/{run}/{path}", content=body, params={**stale, **params})
        assert (reply.status_code, reply.json()["detail"]) == (
            409, f"run {run}: lease taken over: attempt 1 is held by worker {lease['worker']}; worker "
                 f"{lease['worker']} holds attempt 2 no longer")
        assert growth.bytes < SPOOLED


def _zip(entries: dict[str, bytes], method=zipfile.ZIP_DEFLATED) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", method) as archive:
        for name, data in entries.items():
            archive.writestr(name, data)
    return buffer.getvalue()


def test_worker_uploads_stream_to_a_spool_file(server, held):
    """A checkpoint, a recording chunk and a predictions zip of 31 MiB each, on the lease: each
    is written to blobs/.tmp as it arrives and renamed into place, never held whole."""
    run, lease = held
    body = os.urandom(LIMIT - MiB)
    with server.peak("31 MiB checkpoint") as growth:
        reply = server.put(f"/api/worker/runs/{run}/checkpoint", content=body, params={**lease, "iteration": 2})
    assert reply.status_code == 200, reply.text
    assert reply.json()["sha256"] == hashlib.sha256(body).hexdigest() and reply.json()["size"] == len(body)
    assert growth.bytes < SPOOLED
    with server.peak("31 MiB recording chunk") as growth:
        reply = server.put(f"/api/worker/runs/{run}/recording/1", content=body, params={**lease, "offset": 4})
    assert reply.status_code == 200, reply.text
    assert reply.json()["sha256"] == hashlib.sha256(body).hexdigest()
    assert growth.bytes < SPOOLED
    predictions = _zip({"predictions.json": b'{"images": [], "annotations": []}', "masks/cam00/000000.png": body},
                       zipfile.ZIP_STORED)
    with server.peak("31 MiB predictions zip") as growth:
        reply = server.put(f"/api/worker/runs/{run}/predictions", content=predictions, params=lease)
    assert reply.status_code == 200, reply.text
    assert server.services.blobs.read_bytes(reply.json()["sha256"]) == predictions
    assert growth.bytes < SPOOLED


JSON_BOMB = b'{"images": [], "annotations": []}' + b" " * (96 * MiB)  # 96 MiB, deflates to 96 KiB


def test_predictions_zips_over_their_caps_are_refused(server, held):
    """A zip bomb (a 96 MiB predictions.json in 96 KiB), a zip of small entries that expand past
    the total cap, and one of more entries than the cap: refused on upload, before any is read."""
    run, lease = held
    small = _zip({"predictions.json": b"{}"})
    assert server.put(f"/api/worker/runs/{run}/predictions", content=small, params=lease).status_code == 200
    bomb = _zip({"predictions.json": JSON_BOMB})
    ratio = len(JSON_BOMB) // zipfile.ZipFile(io.BytesIO(bomb)).getinfo("predictions.json").compress_size
    wide = _zip({"predictions.json": b"{}", **{f"masks/cam00/{k:06d}.png": bytes(MiB - 1) for k in range(200)}})
    many = _zip({"predictions.json": b"{}", **{f"masks/cam00/{k:06d}.png": b"" for k in range(ZIP_ENTRIES)}})
    cases = [
        ("zip bomb", bomb, f"body: zip entry 'predictions.json' expands {ratio}x ({len(JSON_BOMB)} bytes), over the "
                           f"limit of 100x (CROSSVIEW_MAX_ZIP_RATIO)"),
        ("zip over the total", wide, f"body: the zip's entries expand to {2 + 200 * (MiB - 1)} bytes, over the limit "
                                     f"of {ZIP_BYTES} (CROSSVIEW_MAX_ZIP_BYTES)"),
        ("zip of too many entries", many, f"body: the zip has {ZIP_ENTRIES + 1} entries, over the limit of "
                                          f"{ZIP_ENTRIES} (CROSSVIEW_MAX_ZIP_ENTRIES)"),
    ]
    for what, payload, detail in cases:
        assert len(payload) < LIMIT
        with server.refused(what) as growth:
            reply = server.put(f"/api/worker/runs/{run}/predictions", content=payload, params=lease)
        assert (reply.status_code, reply.json()["detail"]) == (422, detail), what
        assert growth.bytes < SPOOLED


def test_predictions_coco_is_streamed_from_the_zip(server, held):
    """A predictions zip stored before the caps (a 96 MiB predictions.json) read with
    ``?format=coco`` by a user: streamed out of the zip, never read whole."""
    from crossview.server.store.predictions import PREDICTIONS_KEY, store_predictions

    run, lease = held
    services = server.services
    sha = store_predictions(services.db, services.blobs,
                            services.blobs.stage_bytes(_zip({"predictions.json": JSON_BOMB}), "application/zip"))
    services.runs.finish(run, lease["worker"], lease["attempt"], "succeeded", result={PREDICTIONS_KEY: sha})
    path = f"/api/runs/{run}/predictions"
    assert server.get(path, params={"format": "zip"}).status_code == 200
    digest, size = hashlib.sha256(), 0
    with server.peak("GET ?format=coco of a 96 MiB predictions.json") as growth:
        with server.stream("GET", path, params={"format": "coco"}) as reply:
            assert (reply.status_code, reply.headers["content-type"]) == (200, "application/json")
            for block in reply.iter_bytes():
                digest.update(block)
                size += len(block)
    assert (size, digest.hexdigest()) == (len(JSON_BOMB), hashlib.sha256(JSON_BOMB).hexdigest())
    assert growth.bytes < SPOOLED
