"""Runs over HTTP: listing, state moves, metrics, recording, checkpoint, log, predictions.

What the worker endpoints will write (issue "Workers") is written here through the stores.
"""
from __future__ import annotations

import io
import json
import math
import zipfile

import pytest

from crossview.server.store.predictions import PREDICTIONS_KEY, store_predictions
from crossview.server.store.runs import NewRun
from crossview.server.store.worker_runs import WorkerRunStore
from tests.server.holder import Holder
from tests.server.snapshot import unchanged


@pytest.fixture
def runs(api):
    """Five queued runs on one rig (no comparison), by id."""
    services = api.services
    rig = services.rigs.create("dome")
    manifest = services.rigs.manifest(rig.id)
    made = services.runs.create([NewRun(rig.id, manifest.id, manifest.hash, {"method": m}, m, ["cam00"])
                                 for m in ("no_aug", "prior", "cross", "cross", "cross")])
    return [r.id for r in made]


def test_runs_page_by_cursor_and_filter_by_state(api, runs):
    first = api.get("/api/runs", params={"limit": 2}).json()
    assert [r["id"] for r in first["runs"]] == runs[:2] and first["next_cursor"] == runs[1]
    second = api.get("/api/runs", params={"limit": 2, "cursor": first["next_cursor"]}).json()
    third = api.get("/api/runs", params={"limit": 2, "cursor": second["next_cursor"]}).json()
    assert [r["id"] for r in second["runs"] + third["runs"]] == runs[2:] and third["next_cursor"] is None
    api.services.runs.cancel(runs[1])
    cancelled = api.get("/api/runs", params={"state": "cancelled"}).json()
    assert [r["id"] for r in cancelled["runs"]] == [runs[1]]
    assert api.get("/api/runs", params={"comparison": 1}).json() == {"runs": [], "next_cursor": None}
    bad = api.get("/api/runs", params={"state": "sleeping"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "state"]
    one = api.get(f"/api/runs/{runs[2]}").json()
    assert (one["id"], one["method"], one["state"], one["spec"], one["result"]) == (runs[2], "cross", "queued",
                                                                                   {"method": "cross"}, None)


def test_runs_filter_by_rig_and_page_within_it(api, runs):
    services = api.services
    ring = services.rigs.create("ring")
    manifest = services.rigs.manifest(ring.id)
    ring_runs = [r.id for r in services.runs.create([NewRun(ring.id, manifest.id, manifest.hash, {"method": m}, m,
                                                            ["cam00"]) for m in ("no_aug", "cross", "cross")])]
    dome = api.get(f"/api/runs/{runs[0]}").json()["rig_id"]
    listed = api.get("/api/runs", params={"rig": ring.id}).json()
    assert [r["id"] for r in listed["runs"]] == ring_runs and {r["rig_id"] for r in listed["runs"]} == {ring.id}
    assert [r["id"] for r in api.get("/api/runs", params={"rig": dome}).json()["runs"]] == runs
    # With the other filters and the cursor: the page stays within the rig.
    first = api.get("/api/runs", params={"rig": ring.id, "state": "queued", "limit": 2}).json()
    assert [r["id"] for r in first["runs"]] == ring_runs[:2] and first["next_cursor"] == ring_runs[1]
    rest = api.get("/api/runs", params={"rig": ring.id, "limit": 2, "cursor": first["next_cursor"]}).json()
    assert [r["id"] for r in rest["runs"]] == ring_runs[2:] and rest["next_cursor"] is None
    # A rig that does not exist lists nothing, as a comparison that does not exist; a bad id is refused.
    assert api.get("/api/runs", params={"rig": 999}).json() == {"runs": [], "next_cursor": None}
    for bad in ("0", "-1", "x", "99999999999999999999"):
        answer = api.get("/api/runs", params={"rig": bad})
        assert answer.status_code == 422 and answer.json()["detail"][0]["loc"] == ["query", "rig"], bad


def test_the_listing_carries_each_run_s_last_loss_iteration_iou_and_worker(api, runs):
    services = api.services
    blank = api.get("/api/runs").json()["runs"][0]
    assert (blank["iteration"], blank["loss"], blank["eval_iou"], blank["worker"]) == (None, None, None, None)
    gpu = services.runs.register_worker("gpu-a")
    claimed = services.runs.claim(gpu, lease_seconds=60)
    WorkerRunStore(services.db, services.blobs).add_metrics(
        claimed.id, gpu, claimed.attempt, [("loss/total", i, 1.0 / (1 + i)) for i in range(1, 41)]
        + [("metric/iou", 20, 0.25), ("metric/iou", 40, 0.5), ("loss/labeled", 45, 9.0)])
    going = api.get("/api/runs", params={"state": "running"}).json()["runs"]
    assert [(r["id"], r["iteration"], r["loss"], r["eval_iou"], r["worker"], r["iou"]) for r in going] == [
        (claimed.id, 40, 1.0 / 41, 0.5, "gpu-a", None)]
    services.runs.finish(claimed.id, gpu, claimed.attempt, "failed", error="out of memory")
    # Finished, the lease is gone; the worker of its attempt is still named.
    done = api.get(f"/api/runs/{claimed.id}").json()
    listed = api.get("/api/runs", params={"state": "failed"}).json()["runs"][0]
    assert (done["lease_owner"], listed["worker"], listed["iteration"]) == (None, "gpu-a", 40)
    # Retried and taken by another worker: the listing names the new one.
    services.runs.retry(claimed.id)
    other = services.runs.register_worker("gpu-b")
    assert services.runs.claim(other, lease_seconds=60).id == claimed.id
    again = next(r for r in api.get("/api/runs").json()["runs"] if r["id"] == claimed.id)
    assert (again["state"], again["attempt"], again["worker"]) == ("running", 2, "gpu-b")


def test_unknown_runs_answer_404_and_change_nothing(api, runs):
    for method, path in [("GET", "/api/runs/99"), ("POST", "/api/runs/99/cancel"), ("POST", "/api/runs/99/retry"),
                         ("GET", "/api/runs/99/metrics"), ("GET", "/api/runs/99/recording.rrd"),
                         ("GET", "/api/runs/99/checkpoint"), ("GET", "/api/runs/99/log"),
                         ("GET", "/api/runs/99/predictions")]:
        with unchanged(api.services):
            reply = api.request(method, path)
        assert (reply.status_code, reply.json()) == (404, {"detail": "run 99 not found"}), path


def test_cancel_and_retry_answer_409_naming_the_state(api, runs):
    worker = api.services.runs.register_worker("w")
    running = api.services.runs.claim(worker, lease_seconds=60)
    assert running.id == runs[0]
    with unchanged(api.services):
        reply = api.post(f"/api/runs/{runs[1]}/retry")
    assert (reply.status_code, reply.json()) == (409, {"detail": f"run {runs[1]} is queued; only a failed or "
                                                                 "cancelled run can be retried"})
    with unchanged(api.services):
        reply = api.post(f"/api/runs/{runs[0]}/retry")
    assert (reply.status_code, reply.json()) == (409, {"detail": f"run {runs[0]} is running; only a failed or "
                                                                 "cancelled run can be retried"})
    cancelled = api.post(f"/api/runs/{runs[0]}/cancel")
    assert cancelled.status_code == 200 and cancelled.json()["state"] == "cancelled"
    # The worker learns it from its next heartbeat.
    assert api.services.runs.heartbeat(runs[0], worker, running.attempt, 60) == "cancelled"
    with unchanged(api.services):
        reply = api.post(f"/api/runs/{runs[0]}/cancel")
    assert (reply.status_code, reply.json()) == (409, {"detail": f"run {runs[0]} is cancelled; only a queued or "
                                                                 "running run can be cancelled"})
    again = api.post(f"/api/runs/{runs[0]}/retry").json()
    assert (again["state"], again["attempt"]) == ("queued", 1)
    finished = api.services.runs.claim(worker, lease_seconds=60)
    api.services.runs.finish(finished.id, worker, finished.attempt, "succeeded", result={"metrics": {"iou": 0.5}})
    with unchanged(api.services):
        reply = api.post(f"/api/runs/{finished.id}/cancel")
    assert (reply.status_code, reply.json()) == (409, {"detail": f"run {finished.id} is succeeded; only a queued "
                                                                 "or running run can be cancelled"})
    assert api.get(f"/api/runs/{finished.id}").json()["iou"] == 0.5


def test_metrics_downsample_in_buckets_that_keep_every_spike(api, runs):
    held = Holder(api.services)
    run = held.run
    values = [1.0 / (1 + i) for i in range(10_000)]
    values[4321] = 50.0  # a one-iteration divergence
    values[7777] = -3.0
    held.metrics([("loss/total", i, v) for i, v in enumerate(values)]
                 + [("metric/iou", i, 0.1 * k) for k, i in enumerate(range(0, 10_000, 2000))])
    reply = api.get(f"/api/runs/{run}/metrics", params={"max_points": 100})
    assert reply.status_code == 200
    body = reply.json()
    assert (body["run"], body["max_points"]) == (run, 100)
    loss, iou = (next(s for s in body["series"] if s["name"] == n) for n in ("loss/total", "metric/iou"))
    assert (loss["count"], loss["downsampled"], len(loss["iteration"])) == (10_000, True, 100)
    assert max(loss["max"]) == 50.0 and min(loss["min"]) == -3.0
    assert (loss["iteration"][-1], loss["value"][-1]) == (9999, values[9999])
    # Each bucket is 100 iterations: its last point, and its extremes.
    k = 4321 // 100
    assert loss["iteration"][k] == k * 100 + 99 and loss["max"][k] == 50.0
    assert loss["value"][k] == values[k * 100 + 99] and loss["min"][k] == min(values[k * 100:k * 100 + 100])
    assert iou == {"name": "metric/iou", "count": 5, "downsampled": False, "iteration": [0, 2000, 4000, 6000, 8000],
                   "value": [0.0, 0.1, 0.2, 0.30000000000000004, 0.4],
                   "min": [0.0, 0.1, 0.2, 0.30000000000000004, 0.4], "max": [0.0, 0.1, 0.2, 0.30000000000000004, 0.4]}
    only = api.get(f"/api/runs/{run}/metrics", params={"names": "metric/iou,nope"}).json()
    assert [s["name"] for s in only["series"]] == ["metric/iou"]
    repeated = api.get(f"/api/runs/{run}/metrics", params=[("names", "metric/iou"), ("names", "loss/total")]).json()
    assert [s["name"] for s in repeated["series"]] == ["loss/total", "metric/iou"]
    assert len(repeated["series"][0]["iteration"]) == 1000
    bad = api.get(f"/api/runs/{run}/metrics", params={"max_points": 0})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "max_points"]


def test_a_diverged_metric_goes_out_as_null(api, runs):
    # (NaN is not tried: SQLite stores it as NULL, which the NOT NULL value column refuses.)
    held = Holder(api.services)
    held.metrics([("loss/total", 0, 1.0), ("loss/total", 1, math.inf), ("loss/total", 2, -math.inf)])
    series = api.get(f"/api/runs/{held.run}/metrics").json()["series"][0]
    assert series["value"] == [1.0, None, None]


def test_the_recording_serves_every_chunk_so_far_with_ranges_and_etags(api, runs):
    held = Holder(api.services)
    run = held.run
    assert api.get(f"/api/runs/{run}/recording.rrd").json() == {"detail": f"run {run} has no recording yet"}
    first, second, later = b"A" * 100, b"B" * 50, b"C" * 30
    held.chunk(0, first)
    whole = api.get(f"/api/runs/{run}/recording.rrd")
    assert (whole.status_code, whole.content) == (200, first)
    assert whole.headers["accept-ranges"] == "bytes" and whole.headers["content-length"] == "100"
    tag = whole.headers["etag"]
    assert api.get(f"/api/runs/{run}/recording.rrd", headers={"If-None-Match": tag}).status_code == 304
    held.chunk(100, second)  # the run goes on: the stream grows
    held.chunk(100, second)  # the same chunk again (a retried upload) changes nothing
    held.chunk(150, later)
    grown = api.get(f"/api/runs/{run}/recording.rrd", headers={"If-None-Match": tag})
    assert (grown.status_code, grown.content) == (200, first + second + later)
    assert grown.headers["etag"] != tag
    tag = grown.headers["etag"]
    part = api.get(f"/api/runs/{run}/recording.rrd", headers={"Range": "bytes=95-104"})
    assert (part.status_code, part.content, part.headers["content-range"]) == (206, b"A" * 5 + b"B" * 5,
                                                                              "bytes 95-104/180")
    tail = api.get(f"/api/runs/{run}/recording.rrd", headers={"Range": "bytes=-10"})
    assert (tail.status_code, tail.content) == (206, b"C" * 10)
    rest = api.get(f"/api/runs/{run}/recording.rrd", headers={"Range": "bytes=170-"})
    assert (rest.status_code, rest.content, rest.headers["content-range"]) == (206, b"C" * 10, "bytes 170-179/180")
    past = api.get(f"/api/runs/{run}/recording.rrd", headers={"Range": "bytes=180-"})
    assert (past.status_code, past.headers["content-range"]) == (416, "bytes */180")
    fresh = api.get(f"/api/runs/{run}/recording.rrd", headers={"Range": "bytes=0-9", "If-Range": tag})
    assert (fresh.status_code, fresh.content) == (206, b"A" * 10)
    stale = api.get(f"/api/runs/{run}/recording.rrd", headers={"Range": "bytes=0-9", "If-Range": '"old"'})
    assert (stale.status_code, len(stale.content)) == (200, 180)  # the client's copy is outdated: all of it
    head = api.head(f"/api/runs/{run}/recording.rrd")
    assert (head.status_code, head.headers["content-length"], head.content) == (200, "180", b"")
    # The bundled viewer's origin (the server's own) gets a CORS answer; nothing else is CORS-open
    # (other origins: tests/security/test_origins.py).
    own = f"http://127.0.0.1:{api.server.port}"
    cors = api.get(f"/api/runs/{run}/recording.rrd", headers={"Origin": own})
    assert cors.headers["access-control-allow-origin"] == own
    assert "access-control-allow-origin" not in api.get(f"/api/runs/{run}/recording.rrd",
                                                        headers={"Origin": "https://app.rerun.io"}).headers
    assert "access-control-allow-origin" not in api.get(f"/api/runs/{run}", headers={"Origin": "https://x"}).headers


def _scalar_iterations(path, recording_id: str) -> list[int]:
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    assert [e.recording_id for e in reader.recordings()] == [recording_id]
    return sorted(i for chunk in reader.stream() if chunk.entity_path.lstrip("/") == "loss/total"
                  for i in chunk.to_record_batch().column("iteration").to_pylist())


def test_a_real_recording_uploaded_in_pieces_opens_with_rerun_s_reader(api, runs, tmp_path):
    from crossview.recording import RunRecorder

    held = Holder(api.services)
    segments = []
    for attempt, iterations in ((1, range(0, 3)), (2, range(3, 6))):  # a run resumed on a second worker
        rrd = tmp_path / f"attempt-{attempt}.rrd"
        with RunRecorder(rrd, str(held.run)) as recorder:  # recording id = run id, as the worker records
            for iteration in iterations:
                recorder.log_scalars(iteration, {"loss/total": 1.0 / (1 + iteration)})
        segments.append(rrd.read_bytes())
    cut = len(segments[0]) // 3  # an upload boundary anywhere in the file
    held.chunk(0, segments[0][:cut])
    held.chunk(cut, segments[0][cut:])
    first = tmp_path / "first.rrd"
    first.write_bytes(api.get(f"/api/runs/{held.run}/recording.rrd").content)
    assert first.read_bytes() == segments[0] and _scalar_iterations(first, str(held.run)) == [0, 1, 2]
    held.lapse_and_reclaim().chunk(0, segments[1])
    whole = tmp_path / "whole.rrd"
    whole.write_bytes(api.get(f"/api/runs/{held.run}/recording.rrd").content)
    assert _scalar_iterations(whole, str(held.run)) == [0, 1, 2, 3, 4, 5]
    second = tmp_path / "second.rrd"
    second.write_bytes(api.get(f"/api/runs/{held.run}/recording.rrd", params={"segment": 2}).content)
    assert second.read_bytes() == segments[1] and _scalar_iterations(second, str(held.run)) == [3, 4, 5]
    assert api.get(f"/api/runs/{held.run}/recording.rrd", params={"segment": 3}).json() == {
        "detail": f"run {held.run} has no segment 3 of its recording yet"}


def test_the_latest_checkpoint_and_the_log(api, runs):
    held = Holder(api.services)
    run = held.run
    assert api.get(f"/api/runs/{run}/checkpoint").json() == {"detail": f"run {run} has no checkpoint yet"}
    assert api.get(f"/api/runs/{run}/log").text == ""
    held.checkpoint(100, b"ckpt-100")
    held.checkpoint(200, b"ckpt-200")
    reply = api.get(f"/api/runs/{run}/checkpoint")
    assert (reply.content, reply.headers["x-checkpoint-iteration"]) == (b"ckpt-200", "200")
    assert f'filename="run-{run}-checkpoint-200.pt"' in reply.headers["content-disposition"]
    held.log("iteration 200 loss 0.1\n")
    log = api.get(f"/api/runs/{run}/log")
    assert (log.text, log.headers["content-type"]) == ("iteration 200 loss 0.1\n", "text/plain; charset=utf-8")


def _predictions_zip() -> tuple[bytes, dict]:
    import cv2
    import numpy as np

    coco = {"images": [{"id": 1, "file_name": "cam00/000000.png", "camera": "cam00", "frame": 0, "width": 4,
                        "height": 3}], "annotations": [], "categories": [{"id": 1, "name": "subject"}]}
    mask = np.zeros((3, 4), np.uint8)
    mask[1, 2] = 255
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("masks/cam00/000000.png", cv2.imencode(".png", mask)[1].tobytes())
        archive.writestr("predictions.json", json.dumps(coco))
    return buffer.getvalue(), coco


def test_predictions_download_as_png_zip_and_coco_json(api, runs):
    worker = api.services.runs.register_worker("w")
    claimed = api.services.runs.claim(worker, lease_seconds=60)
    missing = api.get(f"/api/runs/{claimed.id}/predictions")
    assert missing.json() == {"detail": f"run {claimed.id} has no predictions (state running; a worker uploads "
                                        "them when the run succeeds)"}
    data, coco = _predictions_zip()
    staged = api.services.blobs.stage_bytes(data, "application/zip")
    sha = store_predictions(api.services.db, api.services.blobs, staged)
    api.services.runs.finish(claimed.id, worker, claimed.attempt, "succeeded", result={PREDICTIONS_KEY: sha})
    archive = api.get(f"/api/runs/{claimed.id}/predictions")
    assert (archive.status_code, archive.content, archive.headers["content-type"]) == (200, data, "application/zip")
    assert api.get(f"/api/runs/{claimed.id}/predictions", params={"format": "coco"}).json() == coco
    bad = api.get(f"/api/runs/{claimed.id}/predictions", params={"format": "tiff"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "format"]


def test_one_view_s_predicted_mask_is_served_as_png(api, runs):
    """GET /api/runs/{id}/predictions/{camera}/{frame}.png: the zip's entry of that view, byte for
    byte (the mask editor starts from it); 404 naming what is missing; 422 on a bad name or frame."""
    worker = api.services.runs.register_worker("w")
    claimed = api.services.runs.claim(worker, lease_seconds=60)
    path = f"/api/runs/{claimed.id}/predictions/cam00/0.png"
    with unchanged(api.services):
        missing = api.get(path)
    assert (missing.status_code, missing.json()) == (404, {"detail": f"run {claimed.id} has no predictions (state "
                                                                     "running; a worker uploads them when the run "
                                                                     "succeeds)"})
    data, _ = _predictions_zip()
    sha = store_predictions(api.services.db, api.services.blobs, api.services.blobs.stage_bytes(data, "application/zip"))
    api.services.runs.finish(claimed.id, worker, claimed.attempt, "succeeded", result={PREDICTIONS_KEY: sha})
    entry = zipfile.ZipFile(io.BytesIO(data)).read("masks/cam00/000000.png")
    for frame in ("0", "000000"):
        reply = api.get(f"/api/runs/{claimed.id}/predictions/cam00/{frame}.png")
        assert (reply.status_code, reply.headers["content-type"], reply.content) == (200, "image/png", entry)
    assert reply.headers["etag"] == f'"{sha}-cam00-0"'
    for camera, frame in (("cam01", 0), ("cam00", 1)):
        with unchanged(api.services):
            reply = api.get(f"/api/runs/{claimed.id}/predictions/{camera}/{frame}.png")
        assert (reply.status_code, reply.json()) == (404, {"detail": f"camera, frame: run {claimed.id}'s predictions "
                                                                     f"hold no mask of camera {camera!r} at frame "
                                                                     f"{frame}"})
    for bad, loc in (("bad%20name/0.png", "camera"), ("cam00/-1.png", "frame"), ("cam00/x.png", "frame"),
                     (f"cam00/{2**31}.png", "frame")):
        reply = api.get(f"/api/runs/{claimed.id}/predictions/{bad}")
        assert reply.status_code == 422 and reply.json()["detail"][0]["loc"] == ["path", loc], (bad, reply.text)
    assert api.get("/api/runs/99/predictions/cam00/0.png").json() == {"detail": "run 99 not found"}
    # With tokens, a user's token reads it (as the pages send it: a bearer header); a worker's does not.
    _, user = api.services.tokens.create("alice", "user")
    _, worker_token = api.services.tokens.create("gpu", "worker")
    path = f"/api/runs/{claimed.id}/predictions/cam00/0.png"
    assert api.get(path).status_code == 401
    assert api.get(path, headers={"Authorization": f"Bearer {worker_token}"}).status_code == 403
    assert api.get(path, headers={"Authorization": f"Bearer {user}"}).content == entry


def test_with_tokens_the_recording_takes_a_bearer_header_or_the_run_s_signed_link(api, runs):
    Holder(api.services).chunk(0, b"rrd")
    _, user = api.services.tokens.create("alice", "user")
    _, worker = api.services.tokens.create("gpu", "worker")
    path = f"/api/runs/{runs[0]}/recording.rrd"
    assert api.get(path).status_code == 401
    assert api.get(path, headers={"Authorization": f"Bearer {user}"}).content == b"rrd"
    assert api.get(path, headers={"Authorization": f"Bearer {worker}"}).status_code == 403
    link = api.get(f"/api/runs/{runs[0]}", headers={"Authorization": f"Bearer {user}"}).json()["recording_url"]
    assert api.get(link).content == b"rrd"  # no header: what the viewer sends
    # A token in the query is no longer taken (tests/security/test_origins.py has the details).
    assert api.get(path, params={"token": user}).status_code == 401
    assert api.get(f"/api/runs/{runs[0]}", headers={"Authorization": f"Bearer {worker}"}).status_code == 403


def test_metrics_read_while_the_run_goes_include_every_new_point(api, runs):
    held = Holder(api.services)
    run = held.run
    held.metrics([("loss/total", i, 1.0) for i in range(3000)])
    before = api.get(f"/api/runs/{run}/metrics", params={"max_points": 10}).json()["series"]
    assert [(s["name"], s["count"], max(s["max"])) for s in before] == [("loss/total", 3000, 1.0)]
    # New points (a spike among them), a replayed old one, and a new series arrive after that read.
    held.metrics([("loss/total", i, 9.0 if i == 3500 else 0.5) for i in range(2990, 4000)] + [("lr", 0, 0.001)])
    after = api.get(f"/api/runs/{run}/metrics", params={"max_points": 10}).json()["series"]
    total, lr = after
    assert (total["name"], total["count"], max(total["max"]), total["value"][-1]) == ("loss/total", 4000, 9.0, 0.5)
    assert total["value"][0] == 1.0 and min(total["min"]) == 0.5  # the replay of 2990..2999 kept the stored 1.0
    assert (lr["name"], lr["value"]) == ("lr", [0.001])
    from crossview.server.store.metrics import metric_series

    fresh = metric_series(api.services.db, run, None, 10)  # no cache: the same answer
    assert [s.max for s in fresh] == [total["max"], lr["max"]] and [s.value for s in fresh] == [total["value"],
                                                                                                lr["value"]]
