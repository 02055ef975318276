"""Issue 20, point 7: 500s on bad input. Every number is bounded where it is parsed
(docs/security/bounds.md): ids, frames, versions, segments, byte offsets and ranges, COCO fields.
Each hostile request below answered 500 before (SQLite's integer overflow, ``int()`` of 5,000
digits, an unhashable COCO id, ``int(inf)``); each is sent to a real server (uvicorn on loopback,
on SQLite and on Postgres; the rig key and the Range also to a ``crossview serve`` process) and
must get its exact status (422, 416 where HTTP says so), a detail naming the field, and leave the
store exactly as it was (every row, every blob file).

The rules' texts are spelled out here, not imported: the test is the specification.
"""
from __future__ import annotations

import json

import pytest

from tests.server.rigdata import create_rig, files_of, image_path, loaded_rig, upload_calibration, upload_frames
from tests.server.snapshot import store_snapshot, unchanged

MAX_ID = 2**31 - 1                # ids, frames, versions, attempts, iterations: the store's INTEGER columns
MAX_OFFSET = 2**63 - 1            # byte offsets: BIGINT
MAX_COCO_ID = 2**63 - 1           # COCO ids are matched, never stored: int64, as pycocotools has them
RULE = "a name is 1 to 100 letters, digits, '.', '_' or '-', starts with a letter or digit and has no '..'"
HUGE = 2**70
DIGITS = "1" * 5000
CAMS = ["cam00", "cam01", "cam02", "cam03"]
LE = f"Input should be less than or equal to {MAX_ID}"
TOO_LONG = "Unable to parse input string as an integer, exceeded maximum size"


def errors(reply) -> list[tuple[list, str]]:
    """A 422's (loc, msg) pairs; fails on any other status."""
    assert reply.status_code == 422, (reply.status_code, reply.text)
    return [(e["loc"], e["msg"]) for e in reply.json()["detail"]]


# ------------------------------------------------------------------------------ the rig key
RIG_KEYS = [  # (key in the path, msg)
    ("\u00b2", f"Value error, a rig is named by its id (1 to {MAX_ID}) or its name, and '\u00b2' is not a name "
               f"(it contains '\u00b2'); {RULE}"),
    ("\u0663", f"Value error, a rig is named by its id (1 to {MAX_ID}) or its name, and '\u0663' is not a name "
               f"(it contains '\u0663'); {RULE}"),
    (DIGITS, f"Value error, a rig id is 1 to {MAX_ID}, got '{DIGITS[:32]}...'"),
    (str(HUGE), f"Value error, a rig id is 1 to {MAX_ID}, got '{HUGE}'"),
    ("0", f"Value error, a rig id is 1 to {MAX_ID}, got '0'"),
]


@pytest.mark.parametrize("key, msg", RIG_KEYS, ids=["superscript-2", "arabic-3", "5000-digits", "2**70", "0"])
def test_a_rig_key_that_is_neither_an_id_nor_a_name_is_refused_on_every_rig_route(api, key, msg):
    create_rig(api, "dome")
    from urllib.parse import quote

    k = quote(key)
    with unchanged(api.services):
        replies = [api.get(f"/api/rigs/{k}"), api.patch(f"/api/rigs/{k}", json={"name": "d2"}),
                   api.delete(f"/api/rigs/{k}"), api.get(f"/api/rigs/{k}/manifest"),
                   api.get(f"/api/rigs/{k}/manifests"), api.get(f"/api/rigs/{k}/cameras"),
                   api.get(f"/api/rigs/{k}/frames"), api.get(f"/api/rigs/{k}/masks"),
                   api.delete(f"/api/rigs/{k}/frames/0"), api.delete(f"/api/rigs/{k}/masks/cam00/0"),
                   api.get(f"/api/rigs/{k}/check"), api.post(f"/api/rigs/{k}/roi/estimate"),
                   api.get(f"/api/rigs/{k}/frames/0/hull", params={"target": "cam00"})]
    for reply in replies:
        assert errors(reply) == [(["path", "rig"], msg)], reply.request.url


@pytest.mark.parametrize("key, msg", RIG_KEYS[:3], ids=["superscript-2", "arabic-3", "5000-digits"])
def test_a_comparisons_rig_that_is_neither_an_id_nor_a_name_is_refused(api, key, msg):
    with unchanged(api.services):
        reply = api.post("/api/comparisons", json={"rig": key, "methods": ["no_aug"], "labeled": [1]})
    assert errors(reply) == [(["body", "rig"], msg)]


def test_a_rig_id_in_range_that_names_no_rig_is_404_and_a_name_still_finds_its_rig(api):
    rig = create_rig(api, "dome")
    assert api.get(f"/api/rigs/{MAX_ID}").status_code == 404
    assert api.get(f"/api/rigs/{rig['id']:05d}").json()["name"] == "dome"  # leading zeros: still the id
    assert api.get("/api/rigs/dome").json()["id"] == rig["id"]


def test_the_rig_key_is_refused_by_a_crossview_serve_process(settings):
    import httpx

    from crossview.server.services.container import Services
    from tests.server.conftest import serve_process

    with serve_process(settings) as url, httpx.Client(base_url=url, timeout=60) as http:
        assert http.post("/api/rigs", json={"name": "dome"}).status_code == 201
        services = Services.open(settings)
        try:
            before = store_snapshot(services)
            replies = [http.get("/api/rigs/%C2%B2"), http.get(f"/api/rigs/{DIGITS}/manifest"),
                       http.post("/api/comparisons", json={"rig": DIGITS, "methods": ["no_aug"], "labeled": [1]})]
            assert store_snapshot(services) == before
        finally:
            services.close()
    assert [r.status_code for r in replies] == [422, 422, 422]
    assert [e["loc"] for r in replies for e in r.json()["detail"]] == [["path", "rig"], ["path", "rig"],
                                                                       ["body", "rig"]]


# ------------------------------------------------------------------------------ numbers in rig.json and rig bodies
def _rig_json_with(synth_folder, change) -> bytes:
    data = json.loads((synth_folder / "rig.json").read_text())
    change(data)
    return json.dumps(data).encode()


@pytest.mark.parametrize("change, detail", [
    (lambda d: d["cameras"][0].update(width=2**70),
     f"camera 'cam00' in rig.json: field 'width': image size must be a positive integer up to {MAX_ID}, got {2**70}"),
    (lambda d: d["cameras"][0].update(height=10**400),
     f"camera 'cam00' in rig.json: field 'height': image size must be a positive integer up to {MAX_ID}, got a "
     f"1329-bit integer"),
    (lambda d: d["cameras"][0].update(dist=[10**400, 0, 0, 0]),
     "camera 'cam00' in rig.json: field 'dist': not numeric (int too large to convert to float)"),
    (lambda d: d["cameras"][0]["t"].__setitem__(0, 10**400),
     "camera 'cam00' in rig.json: field 't': not numeric (int too large to convert to float)"),
    (lambda d: d["roi"]["min"].__setitem__(0, 10**400),
     "calibration: field 'roi': not numeric (int too large to convert to float)"),
], ids=["width-2**70", "height-10**400", "dist-10**400", "t-10**400", "roi-10**400"])
def test_numbers_out_of_range_in_rig_json_are_refused(api, synth_folder, change, detail):
    rig = create_rig(api, "dome")
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{rig['id']}/calibration",
                         files=[("files", ("rig.json", _rig_json_with(synth_folder, change), "application/json"))])
    assert (reply.status_code, reply.json()["detail"]) == (422, detail)


def test_rig_json_nested_deeper_than_the_parser_goes_is_refused(api):
    rig = create_rig(api, "dome")
    text = '{"cameras": ' + "[" * 100_000 + "]" * 100_000 + "}"
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{rig['id']}/calibration",
                         files=[("files", ("rig.json", text.encode(), "application/json"))])
    assert (reply.status_code, reply.json()["detail"]) == (422, "calibration: rig.json: nested too deeply")


@pytest.mark.parametrize("number, shown", [("1e999", "Infinity"), ("-1e999", "-Infinity")])
def test_an_infinite_roi_in_a_rig_body_is_refused_and_its_input_shown(api, number, shown):
    """JSON's 1e999 is Python's inf: the 422 echoing it was itself a 500 (JSON has no Infinity)."""
    create_rig(api, "dome")
    body = '{"roi": {"min": [%s, 0, 0], "max": [1, 1, 1]}}' % number
    with unchanged(api.services):
        replies = [api.patch("/api/rigs/dome", content=body, headers={"Content-Type": "application/json"}),
                   api.post("/api/rigs", content=body.replace('{"roi"', '{"name": "d2", "roi"'),
                            headers={"Content-Type": "application/json"})]
    for reply in replies:
        assert reply.status_code == 422, reply.text
        assert [(e["loc"], e["msg"], e["input"]) for e in reply.json()["detail"]] == [
            (["body", "roi", "min", 0], "Input should be a finite number", shown)]


# ------------------------------------------------------------------------------ frames, versions
@pytest.fixture
def loaded(api, synth_folder):
    return loaded_rig(api, synth_folder)["id"]


@pytest.mark.parametrize("value, msg", [(2**63, LE), (HUGE, LE), (-1, "Input should be greater than or equal to 0"),
                                        (DIGITS, TOO_LONG)], ids=["2**63", "2**70", "-1", "5000-digits"])
def test_a_frame_out_of_range_in_a_path_or_query_is_refused(api, loaded, value, msg):
    with unchanged(api.services):
        replies = {("path", "frame"): [api.delete(f"/api/rigs/{loaded}/frames/{value}"),
                                       api.delete(f"/api/rigs/{loaded}/masks/cam00/{value}"),
                                       api.get(f"/api/rigs/{loaded}/frames/{value}/hull", params={"target": "cam00"})],
                   ("query", "frame"): [api.get(f"/api/rigs/{loaded}/check", params={"frame": value}),
                                        api.post(f"/api/rigs/{loaded}/roi/estimate", params={"frame": value})]}
    for (where, field), answers in replies.items():
        for reply in answers:
            assert errors(reply) == [([where, field], msg)], reply.request.url


def test_a_frame_out_of_range_in_a_frames_upload_is_refused(api, synth_folder, loaded):
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{loaded}/frames", data={"camera": ["cam00"], "frame": [str(2**63)]},
                         files=files_of([image_path(synth_folder, "cam00", 0)]))
    assert (reply.status_code, reply.json()["detail"]) == (
        422, "frame[0]: a frame index is <= 2147483647, got 9223372036854775808")


def test_a_camera_in_a_mask_path_that_is_not_a_name_is_refused(api, loaded):
    with unchanged(api.services):
        reply = api.delete(f"/api/rigs/{loaded}/masks/cam%C2%B2/0")
    assert errors(reply) == [(["path", "camera"], f"Value error, 'cam\u00b2' is not a name (it contains '\u00b2'); "
                                                  f"{RULE}")]


@pytest.mark.parametrize("value, msg", [(HUGE, LE), (2**31, LE), (0, "Input should be greater than or equal to 1"),
                                        (DIGITS, TOO_LONG)], ids=["2**70", "2**31", "0", "5000-digits"])
def test_a_manifest_version_out_of_range_is_refused(api, loaded, value, msg):
    with unchanged(api.services):
        replies = [api.get(f"/api/rigs/{loaded}/manifest", params={"version": value}),
                   api.get(f"/api/rigs/{loaded}/check", params={"version": value})]
    for reply in replies:
        assert errors(reply) == [(["query", "version"], msg)]


def test_a_version_in_range_that_the_rig_lacks_is_404(api, loaded):
    reply = api.get(f"/api/rigs/{loaded}/manifest", params={"version": MAX_ID})
    assert (reply.status_code, reply.json()["detail"]) == (404, f"rig '{loaded}' has no manifest version {MAX_ID}")


def test_a_video_offset_out_of_range_is_refused(api, loaded):
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{loaded}/videos", data={"camera": ["cam00"], "offset": [str(HUGE)]},
                         files=[("files", ("a.avi", b"not a video", "video/x-msvideo"))])
    assert errors(reply) == [(["body", "offset", 0], LE)]


@pytest.mark.parametrize("path", ["/api/runs?cursor={v}", "/api/comparisons?cursor={v}", "/api/rigs/{rig}/frames?offset={v}"])
def test_paging_cursors_and_offsets_out_of_range_are_refused(api, loaded, path):
    with unchanged(api.services):
        reply = api.get(path.format(v=HUGE, rig=loaded))
    assert errors(reply)[0][1] == LE


# ------------------------------------------------------------------------------ byte ranges
def _blob_url(api, synth_folder) -> tuple[str, int]:
    rig = create_rig(api, "dome")
    upload_calibration(api, rig["id"], synth_folder)
    upload_frames(api, rig["id"], synth_folder, ["cam00"], [0])
    url = api.get(f"/api/rigs/{rig['id']}/frames").json()[0]["images"][0]["url"]
    return url, len(api.get(url).content)


def _recording_url(api) -> tuple[str, int]:
    from tests.server.test_worker_api import claim, queue_runs, register

    run = queue_runs(api.services, 1)[0]
    worker = register(api)
    lease = {"worker": worker, "attempt": claim(api, worker)["attempt"]}
    put = api.put(f"/api/worker/runs/{run}/recording/1", content=b"0123456789", params={**lease, "offset": 0})
    assert put.status_code == 200, put.text
    return f"/api/runs/{run}/recording.rrd", 10


@pytest.mark.parametrize("kind", ["blob", "recording"])
def test_a_range_past_any_body_is_416_and_huge_ends_are_the_whole_body(api, synth_folder, kind):
    url, size = _blob_url(api, synth_folder) if kind == "blob" else _recording_url(api)
    whole = api.get(url).content
    with unchanged(api.services):
        for start in (DIGITS, str(HUGE), "0" * 4000 + str(size)):
            reply = api.get(url, headers={"Range": f"bytes={start}-"})
            assert (reply.status_code, reply.headers["content-range"]) == (416, f"bytes */{size}"), start[:40]
        for header in (f"bytes=0-{DIGITS}", f"bytes=-{DIGITS}", f"bytes=0-{HUGE}"):
            reply = api.get(url, headers={"Range": header})
            assert (reply.status_code, reply.headers["content-range"], reply.content) == (
                206, f"bytes 0-{size - 1}/{size}", whole), header[:40]
        reply = api.get(url, headers={"Range": "bytes=2-4"})
        assert (reply.status_code, reply.content) == (206, whole[2:5])
        # Not one well-formed range of ASCII digits: ignored (RFC 9110), the whole body.
        for header in ("bytes=\u0661-", "bytes=4-2", "bytes=0-1,3-4", "items=0-1"):
            reply = api.get(url, headers={"Range": header.encode()})
            assert (reply.status_code, reply.content) == (200, whole), header


def test_a_huge_range_is_416_from_a_crossview_serve_process(settings, synth_folder):
    import httpx

    from tests.server.conftest import serve_process

    with serve_process(settings) as url, httpx.Client(base_url=url, timeout=60) as http:
        rig = http.post("/api/rigs", json={"name": "dome"}).json()["id"]
        assert http.post(f"/api/rigs/{rig}/calibration", files=files_of([synth_folder / "rig.json"])).status_code == 200
        assert http.post(f"/api/rigs/{rig}/frames", data={"camera": ["cam00"], "frame": ["0"]},
                         files=files_of([image_path(synth_folder, "cam00", 0)])).status_code == 200
        blob = http.get(f"/api/rigs/{rig}/frames").json()[0]["images"][0]["url"]
        size = len(http.get(blob).content)
        reply = http.get(blob, headers={"Range": f"bytes={DIGITS}-"})
    assert (reply.status_code, reply.headers["content-range"]) == (416, f"bytes */{size}")


# ------------------------------------------------------------------------------ worker routes
@pytest.fixture
def held(api):
    """A queued run claimed by a registered worker: (run, worker, attempt)."""
    from tests.server.test_worker_api import claim, queue_runs, register

    run = queue_runs(api.services, 1)[0]
    worker = register(api)
    return run, worker, claim(api, worker)["attempt"]


def test_ids_out_of_range_in_worker_paths_are_refused(api, held):
    run, worker, attempt = held
    lease = {"worker": worker, "attempt": attempt}
    for bad in (HUGE, 2**31, 0, DIGITS):
        msg = {HUGE: LE, 2**31: LE, 0: "Input should be greater than or equal to 1", DIGITS: TOO_LONG}[bad]
        with unchanged(api.services):
            replies = [api.post(f"/api/worker/runs/{bad}/heartbeat", json=lease),
                       api.post(f"/api/worker/runs/{bad}/metrics", json={**lease, "points": []}),
                       api.put(f"/api/worker/runs/{bad}/recording/1", content=b"x", params={**lease, "offset": 0}),
                       api.put(f"/api/worker/runs/{bad}/checkpoint", content=b"x", params={**lease, "iteration": 1}),
                       api.put(f"/api/worker/runs/{bad}/predictions", content=b"x", params=lease,
                               headers={"Content-Type": "application/zip"}),
                       api.put(f"/api/worker/runs/{bad}/log", json={**lease, "text": ""}),
                       api.post(f"/api/worker/runs/{bad}/release", json=lease),
                       api.post(f"/api/worker/runs/{bad}/result", json={**lease, "state": "failed", "error": "x"}),
                       api.get(f"/api/runs/{bad}")]
        for reply in replies:
            assert errors(reply) == [(["path", "run"], msg)], (bad if bad != DIGITS else "digits", reply.request.url)


@pytest.mark.parametrize("field, value, msg", [
    ("worker", HUGE, LE), ("worker", 0, "Input should be greater than or equal to 1"),
    ("attempt", HUGE, LE), ("attempt", -1, "Input should be greater than or equal to 0"),
])
def test_worker_and_attempt_out_of_range_in_bodies_are_refused(api, held, field, value, msg):
    run, worker, attempt = held
    lease = {"worker": worker, "attempt": attempt, field: value}
    with unchanged(api.services):
        replies = [api.post(f"/api/worker/runs/{run}/heartbeat", json=lease),
                   api.post(f"/api/worker/runs/{run}/metrics", json={**lease, "points": []}),
                   api.put(f"/api/worker/runs/{run}/log", json={**lease, "text": ""}),
                   api.post(f"/api/worker/runs/{run}/release", json=lease),
                   api.post(f"/api/worker/runs/{run}/result", json={**lease, "state": "failed", "error": "x"})]
        if field == "worker":
            replies.append(api.post("/api/worker/claim", json={"worker": value}))
    for reply in replies:
        assert errors(reply) == [(["body", field], msg)], reply.request.url


@pytest.mark.parametrize("field, value, msg", [
    ("worker", HUGE, LE), ("attempt", HUGE, LE), ("worker", DIGITS, TOO_LONG),
])
def test_worker_and_attempt_out_of_range_in_upload_queries_are_refused(api, held, field, value, msg):
    run, worker, attempt = held
    lease = {"worker": worker, "attempt": attempt, field: value}
    with unchanged(api.services):
        replies = [api.put(f"/api/worker/runs/{run}/recording/1", content=b"x", params={**lease, "offset": 0}),
                   api.put(f"/api/worker/runs/{run}/checkpoint", content=b"x", params={**lease, "iteration": 1}),
                   api.put(f"/api/worker/runs/{run}/predictions", content=b"x", params=lease,
                           headers={"Content-Type": "application/zip"})]
    for reply in replies:
        assert errors(reply) == [(["query", field], msg)], reply.request.url


def test_segments_offsets_and_iterations_out_of_range_are_refused(api, held):
    run, worker, attempt = held
    lease = {"worker": worker, "attempt": attempt}
    with unchanged(api.services):
        segment = api.put(f"/api/worker/runs/{run}/recording/{HUGE}", content=b"x", params={**lease, "offset": 0})
        offset = api.put(f"/api/worker/runs/{run}/recording/1", content=b"x", params={**lease, "offset": 2**63})
        iteration = api.put(f"/api/worker/runs/{run}/checkpoint", content=b"x", params={**lease, "iteration": HUGE})
        point = api.post(f"/api/worker/runs/{run}/metrics", json={
            **lease, "points": [{"name": "loss/total", "iteration": 2**31, "value": 1.0}]})
        recording = api.get(f"/api/runs/{run}/recording.rrd", params={"segment": HUGE})
    assert errors(segment) == [(["path", "segment"], LE)]
    assert errors(offset) == [(["query", "offset"], f"Input should be less than or equal to {MAX_OFFSET}")]
    assert errors(iteration) == [(["query", "iteration"], LE)]
    assert errors(point) == [(["body", "points", 0, "iteration"], LE)]
    assert errors(recording) == [(["query", "segment"], LE)]


def test_a_worker_id_in_range_that_names_no_worker_is_404(api, held):
    run, _, attempt = held
    reply = api.post(f"/api/worker/runs/{run}/heartbeat", json={"worker": MAX_ID, "attempt": attempt})
    assert reply.status_code == 404


# ------------------------------------------------------------------------------ COCO fields
COCO_ID = f"an integer from 0 to {MAX_COCO_ID}"


def _coco(**changes) -> dict:
    coco = {"images": [{"id": 1, "file_name": "task/cam00/000000.png", "width": 64, "height": 48}],
            "annotations": [{"id": 1, "image_id": 1, "segmentation": {"size": [48, 64], "counts": [3072]}}]}
    for path, value in changes.items():
        *parents, last = path.split("__")
        target = coco
        for part in parents:
            target = target[int(part)] if part.isdigit() else target[part]
        target[int(last) if last.isdigit() else last] = value
    return coco


COCO_CASES = [  # (id, document, detail after "files[0] (a.json): ")
    ("counts-infinity", _coco(annotations__0__segmentation__counts=[float("inf")]),
     "annotations[0].segmentation.counts[0]: Infinity is not a run length (an integer from 0 to 3072, the image's "
     "pixels)"),
    ("counts-nan", _coco(annotations__0__segmentation__counts=[1536, float("nan"), 1536]),
     "annotations[0].segmentation.counts[1]: NaN is not a run length (an integer from 0 to 3072, the image's pixels)"),
    ("counts-float", _coco(annotations__0__segmentation__counts=[3072.5]),
     "annotations[0].segmentation.counts[0]: 3072.5 is not a run length (an integer from 0 to 3072, the image's "
     "pixels)"),
    ("counts-negative", _coco(annotations__0__segmentation__counts=[1000, -5, 2077]),
     "annotations[0].segmentation.counts[1]: -5 is not a run length (an integer from 0 to 3072, the image's "
     "pixels)"),
    ("counts-huge", _coco(annotations__0__segmentation__counts=[10**30]),
     f"annotations[0].segmentation.counts[0]: {10**30} is not a run length (an integer from 0 to 3072, the image's "
     "pixels)"),
    ("counts-bool", _coco(annotations__0__segmentation__counts=[True]),
     "annotations[0].segmentation.counts[0]: true is not a run length (an integer from 0 to 3072, the image's "
     "pixels)"),
    ("counts-long", _coco(annotations__0__segmentation__counts=[0] * 3074),
     "annotations[0].segmentation.counts: 3074 run lengths; the image's 3072 pixels have at most 3073"),
    ("counts-object", _coco(annotations__0__segmentation__counts={"a": 1}),
     "annotations[0].segmentation.counts: {\"a\": 1} is not RLE counts (a list of run lengths or a compressed RLE "
     "string)"),
    ("counts-string-long", _coco(annotations__0__segmentation__counts="0" * 30_000),
     "annotations[0].segmentation.counts: a compressed RLE string of 30000 characters; the image's 3072 pixels "
     "need at most 21511"),
    ("counts-string-bad", _coco(annotations__0__segmentation__counts="\u00ff"),
     "annotations[0].segmentation.counts: not compressed RLE (bad RLE character '\u00ff')"),
    ("size-huge", _coco(annotations__0__segmentation__size=[10**30, 64]),
     "annotations[0].segmentation.size: [1000000000000000000000000000000, 64] is not the image's [height, width] = "
     "[48, 64]"),
    ("image-id-list", _coco(images__0__id=[1]), f"images[0].id: [1] is not an id ({COCO_ID})"),
    ("image-id-object", _coco(images__0__id={"a": 1}), f"images[0].id: {{\"a\": 1}} is not an id ({COCO_ID})"),
    ("image-id-float", _coco(images__0__id=1.5), f"images[0].id: 1.5 is not an id ({COCO_ID})"),
    ("image-id-bool", _coco(images__0__id=True), f"images[0].id: true is not an id ({COCO_ID})"),
    ("image-id-huge", _coco(images__0__id=2**64), f"images[0].id: {2**64} is not an id ({COCO_ID})"),
    ("image-id-negative", _coco(images__0__id=-1), f"images[0].id: -1 is not an id ({COCO_ID})"),
    ("annotation-image-id-list", _coco(annotations__0__image_id=[1]),
     f"annotations[0].image_id: [1] is not an id ({COCO_ID})"),
    ("annotation-image-id-object", _coco(annotations__0__image_id={"id": 1}),
     f"annotations[0].image_id: {{\"id\": 1}} is not an id ({COCO_ID})"),
    ("annotation-id-list", _coco(annotations__0__id=[1]), f"annotations[0].id: [1] is not an id ({COCO_ID})"),
    ("annotation-image-id-unknown", _coco(annotations__0__image_id=2),
     "annotations[0].image_id: 2 names no image of the file"),
    ("width-bool", _coco(images__0__width=True), "images[0]: width and height must be positive integers"),
    ("polygon-infinity", _coco(annotations__0__segmentation=[[0, 0, 10, 0, float("inf"), 10]]),
     "annotations[0].segmentation[0][4]: Infinity is not a coordinate (a finite number, at most 2147483647 "
     "in size)"),
    ("polygon-huge", _coco(annotations__0__segmentation=[[0, 0, 10, 0, 1e300, 10]]),
     "annotations[0].segmentation[0][4]: 1e+300 is not a coordinate (a finite number, at most 2147483647 in size)"),
    ("polygon-object", _coco(annotations__0__segmentation=[{"x": 1}]),
     "annotations[0].segmentation[0]: {\"x\": 1} is not a polygon (a flat list of at least 3 x, y pairs)"),
]


@pytest.mark.parametrize("document, detail", [c[1:] for c in COCO_CASES], ids=[c[0] for c in COCO_CASES])
def test_coco_fields_out_of_bounds_are_refused_naming_the_field(api, synth_folder, loaded, document, detail):
    data = json.dumps(document).encode()  # Infinity and NaN as Python's json writes them (and reads them)
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{loaded}/masks", files=[("files", ("a.json", data, "application/json"))])
    assert (reply.status_code, reply.json()["detail"]) == (422, f"files[0] (a.json): {detail}")


def test_a_duplicate_coco_image_id_is_refused(api, loaded):
    coco = _coco()
    coco["images"].append({**coco["images"][0], "file_name": "task/cam01/000000.png"})
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{loaded}/masks",
                         files=[("files", ("a.json", json.dumps(coco).encode(), "application/json"))])
    assert (reply.status_code, reply.json()["detail"]) == (422, "files[0] (a.json): images[1].id: 1 is the id of "
                                                                 "images[0] too")


@pytest.mark.parametrize("where", ["counts", "id", "frame"])
def test_a_5000_digit_number_in_coco_is_refused(api, loaded, where):
    """json.loads refuses an integer over 4,300 digits with a ValueError that is no JSONDecodeError."""
    text = json.dumps(_coco())
    if where == "counts":
        text = text.replace("[3072]", f"[{DIGITS}]")
        detail = "files[0] (a.json): not valid JSON (a number of more than 4300 digits)"
    elif where == "id":
        text = text.replace('"images": [{"id": 1', f'"images": [{{"id": {DIGITS}')
        detail = "files[0] (a.json): not valid JSON (a number of more than 4300 digits)"
    else:
        text = text.replace("000000.png", f"{DIGITS}.png")
        detail = (f"files[0] (a.json): images[0]: file_name 'task/cam00/{DIGITS[:21]}...': frame '{DIGITS[:32]}...' "
                  f"is not a frame name (1 to 10 digits, at most 2147483647)")
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{loaded}/masks", files=[("files", ("a.json", text.encode(), "application/json"))])
    assert (reply.status_code, reply.json()["detail"]) == (422, detail)


def test_coco_at_the_bounds_is_taken(api, loaded):
    """The largest id and a label studio-style id 0 match; counts that are the whole image are its mask."""
    coco = _coco(images__0__id=0, annotations__0__image_id=0, annotations__0__id=MAX_COCO_ID,
                 annotations__0__segmentation__counts=[0, 3072])
    reply = api.post(f"/api/rigs/{loaded}/masks",
                     files=[("files", ("a.json", json.dumps(coco).encode(), "application/json"))])
    assert reply.status_code == 200, reply.text
    masks = {(m["camera"], m["frame"]): m for m in api.get(f"/api/rigs/{loaded}/masks").json()}
    assert masks[("cam00", 0)]["pixels"] == 3072


def test_coco_nested_deeper_than_the_parser_goes_is_refused(api, loaded):
    """100,000 nested lists: json.loads raises RecursionError (no JSONDecodeError)."""
    text = '{"images": [], "annotations": ' + "[" * 100_000 + "]" * 100_000 + "}"
    with unchanged(api.services):
        reply = api.post(f"/api/rigs/{loaded}/masks", files=[("files", ("a.json", text.encode(), "application/json"))])
    assert (reply.status_code, reply.json()["detail"]) == (422, "files[0] (a.json): not valid JSON (nested too deeply)")
