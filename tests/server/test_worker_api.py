"""The worker side of the API over real HTTP (uvicorn on loopback), on SQLite and Postgres:
register, claim, heartbeat, metric batches, recording chunks, checkpoints, log tail, release,
result; refusals of a worker that lost its lease; tokens; the lease sweeper."""
from __future__ import annotations

import time

import pytest

from crossview.server.store.runs import NewRun
from crossview.server.store.worker_runs import WorkerRunStore
from tests.server.conftest import serving
from tests.server.snapshot import unchanged


@pytest.fixture
def lapsing(settings):
    """A server whose leases lapse after 2 s (swept every 0.1 s): for the tests of lapsing."""
    with serving(settings, lease_seconds=2.0, lease_sweep_seconds=0.1) as client:
        yield client


@pytest.fixture
def wapi(settings):
    """A server with the default 60 s lease: nothing lapses while a loaded machine runs the test."""
    with serving(settings) as client:
        yield client


def queue_runs(services, count=2, spec=None):
    rig = services.rigs.create(f"rig{time.monotonic_ns()}")
    manifest = services.rigs.manifest(rig.id)
    return [r.id for r in services.runs.create(
        [NewRun(rig.id, manifest.id, manifest.hash, spec or {"iterations": 3}, "no_aug", ["cam00"])
         for _ in range(count)])]


def register(api, name="w", **headers):
    reply = api.post("/api/worker/register", json={"name": name, "host": "h", "device": "cpu",
                                                   "torch_version": "x"}, headers=headers)
    assert reply.status_code == 201, reply.text
    return reply.json()["id"]


def claim(api, worker, **headers):
    reply = api.post("/api/worker/claim", json={"worker": worker}, headers=headers)
    assert reply.status_code in (200, 204), reply.text
    return reply.json() if reply.status_code == 200 else None


def test_claim_gives_the_oldest_queued_run_then_nothing(wapi):
    runs = queue_runs(wapi.services, 2)
    w = register(wapi)
    first, second = claim(wapi, w), claim(wapi, w)
    assert (first["run"], first["attempt"], first["segment"], first["recording_id"]) == (runs[0], 1, 1, str(runs[0]))
    assert first["resume"] is None and first["method"] == "no_aug" and first["labeled_cameras"] == ["cam00"]
    assert first["manifest_url"] == f"/api/manifests/{first['manifest_hash']}"
    assert wapi.get(first["manifest_url"]).status_code == 200
    assert second["run"] == runs[1]
    assert wapi.post("/api/worker/claim", json={"worker": w}).status_code == 204
    store = WorkerRunStore(wapi.services.db, wapi.services.blobs)
    assert store.claim_log() == [(runs[0], 1, w, None), (runs[1], 1, w, None)]


def test_heartbeat_renews_and_carries_cancellation(lapsing):
    run = queue_runs(lapsing.services, 1)[0]
    w = register(lapsing)
    c = claim(lapsing, w)
    lease = {"worker": w, "attempt": c["attempt"]}
    for _ in range(5):  # 5 x 0.5 s > the 2 s lease: only the heartbeats keep it
        time.sleep(0.5)
        reply = lapsing.post(f"/api/worker/runs/{run}/heartbeat", json=lease)
        assert reply.json() == {"state": "running", "lease_seconds": 2.0}, reply.text
    assert lapsing.services.runs.get(run).state == "running"
    lapsing.services.runs.cancel(run)
    reply = lapsing.post(f"/api/worker/runs/{run}/heartbeat", json=lease)
    assert reply.status_code == 200 and reply.json()["state"] == "cancelled"
    reply = lapsing.post(f"/api/worker/runs/{run}/metrics", json={**lease, "points": [
        {"name": "loss/total", "iteration": 1, "value": 1.0}]})
    assert reply.status_code == 409 and reply.json()["detail"] == f"run {run} was cancelled"


def test_metric_batches_are_idempotent_by_run_name_iteration(wapi):
    run = queue_runs(wapi.services, 1)[0]
    w = register(wapi)
    lease = {"worker": w, "attempt": claim(wapi, w)["attempt"]}
    points = [{"name": "loss/total", "iteration": i, "value": 1.0 / i} for i in range(1, 6)]
    first = wapi.post(f"/api/worker/runs/{run}/metrics", json={**lease, "points": points})
    assert first.json() == {"received": 5, "stored": 5}
    again = wapi.post(f"/api/worker/runs/{run}/metrics", json={**lease, "points": points[2:] + [
        {"name": "loss/total", "iteration": 3, "value": 99.0}, {"name": "lr", "iteration": 3, "value": 0.1}]})
    assert again.json() == {"received": 5, "stored": 1}
    series = wapi.services.runs.metrics(run)
    assert series["loss/total"] == [(i, 1.0 / i) for i in range(1, 6)]  # the first value stays
    assert series["lr"] == [(3, 0.1)]


def test_stored_counts_new_points_of_a_batch_larger_than_one_insert_page(wapi):
    """``stored`` comes from the insert's RETURNING rows, which SQLAlchemy sends in pages of
    1,000 rows: a 2,500-point batch half of which was stored before counts every page."""
    run = queue_runs(wapi.services, 1)[0]
    w = register(wapi)
    lease = {"worker": w, "attempt": claim(wapi, w)["attempt"]}
    url = f"/api/worker/runs/{run}/metrics"
    early = [{"name": "loss/total", "iteration": i, "value": 1.0} for i in range(0, 2500, 2)]
    assert wapi.post(url, json={**lease, "points": early}).json() == {"received": 1250, "stored": 1250}
    every = [{"name": "loss/total", "iteration": i, "value": 2.0} for i in range(2500)]
    assert wapi.post(url, json={**lease, "points": every}).json() == {"received": 2500, "stored": 1250}
    stored = wapi.services.runs.metrics(run)["loss/total"]
    assert len(stored) == 2500 and all(v == (1.0 if i % 2 == 0 else 2.0) for i, v in stored)


def test_recording_chunks_at_offsets(wapi):
    run = queue_runs(wapi.services, 1)[0]
    w = register(wapi)
    lease = {"worker": w, "attempt": claim(wapi, w)["attempt"]}

    def put(offset, data, segment=1):
        return wapi.put(f"/api/worker/runs/{run}/recording/{segment}", content=data,
                        params={**lease, "offset": offset})

    assert put(0, b"abc").json()["new"] is True
    assert put(0, b"abc").json()["new"] is False          # a re-sent chunk is accepted
    with unchanged(wapi.services):
        other = put(0, b"xyz")
        gap = put(10, b"def")
        wrong_segment = put(3, b"def", segment=2)
    assert other.status_code == 409 and "other bytes at offset 0" in other.json()["detail"]
    assert gap.status_code == 409 and gap.json()["detail"] == (
        f"offset: run {run} segment 1 holds 3 bytes; the next chunk starts at 3, not 10")
    assert wrong_segment.status_code == 422 and "segment" in wrong_segment.json()["detail"]
    appended = put(3, b"defg").json()
    assert (appended["offset"], appended["size"], appended["new"]) == (3, 4, True)
    chunks = WorkerRunStore(wapi.services.db, wapi.services.blobs).chunks(run)
    assert [(c.segment, c.offset, c.size) for c in chunks] == [(1, 0, 3), (1, 3, 4)]
    assert b"".join(wapi.services.blobs.read_bytes(c.sha256) for c in chunks) == b"abcdefg"


def test_checkpoint_log_and_result(wapi):
    run = queue_runs(wapi.services, 1)[0]
    w = register(wapi)
    lease = {"worker": w, "attempt": claim(wapi, w)["attempt"]}
    for iteration, data in ((2, b"two"), (4, b"four"), (4, b"again")):
        reply = wapi.put(f"/api/worker/runs/{run}/checkpoint", content=data, params={**lease, "iteration": iteration})
        assert reply.status_code == 200, reply.text
    store = WorkerRunStore(wapi.services.db, wapi.services.blobs)
    latest = store.latest_checkpoint(run)
    assert latest.iteration == 4 and wapi.services.blobs.read_bytes(latest.sha256) == b"four"
    assert wapi.put(f"/api/worker/runs/{run}/log", json={**lease, "text": "line 1\nline 2\n"}).status_code == 204
    assert store.log_tail(run) == "line 1\nline 2\n"
    reply = wapi.post(f"/api/worker/runs/{run}/result", json={**lease, "state": "succeeded",
                                                              "result": {"metrics": {"iou": 0.5}}})
    assert reply.json() == {"run": run, "state": "succeeded"}
    record = wapi.services.runs.get(run)
    assert (record.state, record.result, record.lease_owner) == ("succeeded", {"metrics": {"iou": 0.5}}, None)
    assert store.claim_log(run) == [(run, 1, w, "succeeded")]
    late = wapi.post(f"/api/worker/runs/{run}/heartbeat", json=lease)
    assert late.status_code == 409 and late.json()["detail"] == f"run {run} is already succeeded"


def test_failed_result_keeps_the_traceback_tail(wapi):
    run = queue_runs(wapi.services, 1)[0]
    w = register(wapi)
    lease = {"worker": w, "attempt": claim(wapi, w)["attempt"]}
    reply = wapi.post(f"/api/worker/runs/{run}/result", json={**lease, "state": "failed",
                                                              "error": "Traceback ...\nValueError: boom"})
    assert reply.json()["state"] == "failed"
    assert wapi.services.runs.get(run).error.endswith("ValueError: boom")
    assert wapi.post("/api/worker/claim", json={"worker": w}).status_code == 204  # never retried on its own


def test_the_sweeper_requeues_a_lapsed_lease(lapsing):
    run = queue_runs(lapsing.services, 1)[0]
    w = register(lapsing)
    lease = {"worker": w, "attempt": claim(lapsing, w)["attempt"]}
    deadline = time.monotonic() + 20
    while lapsing.services.runs.get(run).state != "queued":  # the sweeper (2 s lease, 0.1 s sweeps)
        assert time.monotonic() < deadline, "the lapsed lease was never requeued"
        time.sleep(0.05)
    lapsed = lapsing.post(f"/api/worker/runs/{run}/heartbeat", json=lease)
    assert lapsed.status_code == 409
    assert lapsed.json()["detail"] == f"run {run}: the lease of attempt 1 lapsed and the run went back to the queue"
    store = WorkerRunStore(lapsing.services.db, lapsing.services.blobs)
    assert store.claim_log(run) == [(run, 1, w, "lease lapsed")]


def test_a_lease_taken_over_refuses_the_late_writer(wapi):
    from datetime import timedelta

    from crossview.server.store.models import utcnow

    run = queue_runs(wapi.services, 1)[0]
    w1, w2 = register(wapi, "w1"), register(wapi, "w2")
    old = {"worker": w1, "attempt": claim(wapi, w1)["attempt"]}
    wapi.put(f"/api/worker/runs/{run}/checkpoint", content=b"ckpt", params={**old, "iteration": 5})
    # The lease lapses (as the sweeper sees it two minutes on), and another worker takes the run.
    assert wapi.services.runs.requeue_lapsed(now=utcnow() + timedelta(seconds=120)) == [run]
    again = claim(wapi, w2)
    assert (again["run"], again["attempt"], again["segment"]) == (run, 2, 2)
    assert again["resume"]["iteration"] == 5 and wapi.get(again["resume"]["url"]).content == b"ckpt"
    with unchanged(wapi.services):
        late = [wapi.post(f"/api/worker/runs/{run}/metrics", json={**old, "points": [
                    {"name": "loss/total", "iteration": 1, "value": 1.0}]}),
                wapi.put(f"/api/worker/runs/{run}/recording/1", content=b"x", params={**old, "offset": 0}),
                wapi.put(f"/api/worker/runs/{run}/checkpoint", content=b"y", params={**old, "iteration": 6}),
                wapi.post(f"/api/worker/runs/{run}/heartbeat", json=old),
                wapi.post(f"/api/worker/runs/{run}/result", json={**old, "state": "succeeded"})]
    taken = f"run {run}: lease taken over: attempt 2 is held by worker {w2}; worker {w1} holds attempt 1 no longer"
    assert [(r.status_code, r.json()["detail"]) for r in late] == [(409, taken)] * 5
    store = WorkerRunStore(wapi.services.db, wapi.services.blobs)
    assert store.claim_log(run) == [(run, 1, w1, "lease lapsed"), (run, 2, w2, None)]


def test_release_requeues_at_once(wapi):
    run = queue_runs(wapi.services, 1)[0]
    w = register(wapi)
    lease = {"worker": w, "attempt": claim(wapi, w)["attempt"]}
    assert wapi.post(f"/api/worker/runs/{run}/release", json=lease).json() == {"run": run, "state": "queued"}
    assert claim(wapi, w)["attempt"] == 2
    store = WorkerRunStore(wapi.services.db, wapi.services.blobs)
    assert store.claim_log(run) == [(run, 1, w, "released"), (run, 2, w, None)]


def test_worker_tokens_reach_only_worker_endpoints_of_their_own_workers(wapi):
    run = queue_runs(wapi.services, 1)[0]
    tokens = wapi.services.tokens
    _, user = tokens.create("alice", "user")
    _, worker_a = tokens.create("box-a", "worker")
    _, worker_b = tokens.create("box-b", "worker")
    auth = lambda t: {"Authorization": f"Bearer {t}"}  # noqa: E731
    assert wapi.post("/api/worker/register", json={"name": "w"}).status_code == 401
    refused = wapi.post("/api/worker/register", json={"name": "w"}, headers=auth(user))
    assert refused.status_code == 403 and refused.json()["detail"] == "this endpoint is for workers; use a worker token"
    assert wapi.get("/api/rigs", headers=auth(worker_a)).status_code == 403
    w = register(wapi, "a", **auth(worker_a))
    with unchanged(wapi.services):
        other = wapi.post("/api/worker/claim", json={"worker": w}, headers=auth(worker_b))
    assert other.status_code == 403 and other.json()["detail"] == f"worker {w} was registered with another token"
    c = claim(wapi, w, **auth(worker_a))
    assert c["run"] == run
    beat = wapi.post(f"/api/worker/runs/{run}/heartbeat", json={"worker": w, "attempt": 1}, headers=auth(worker_b))
    assert beat.status_code == 403
    unknown = wapi.post("/api/worker/claim", json={"worker": 9999}, headers=auth(worker_a))
    assert unknown.status_code == 404 and "worker 9999 not found" in unknown.json()["detail"]


def test_predictions_upload_is_a_zip_under_the_lease(wapi):
    import io
    import zipfile

    run = queue_runs(wapi.services, 1)[0]
    w = register(wapi)
    lease = {"worker": w, "attempt": claim(wapi, w)["attempt"]}
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("predictions.json", "{}")
        archive.writestr("masks/cam00/000000.png", b"png")
    with unchanged(wapi.services):
        not_zip = wapi.put(f"/api/worker/runs/{run}/predictions", content=b"nope", params=lease)
        other = wapi.put(f"/api/worker/runs/{run}/predictions", content=buffer.getvalue(),
                         params={**lease, "attempt": 2})
    assert not_zip.status_code == 422 and not_zip.json()["detail"] == "body: not a zip file"
    assert other.status_code == 409
    stored = wapi.put(f"/api/worker/runs/{run}/predictions", content=buffer.getvalue(), params=lease)
    assert stored.status_code == 200 and wapi.services.blobs.read_bytes(stored.json()["sha256"]) == buffer.getvalue()
    result = {"metrics": {}, "predictions_sha256": stored.json()["sha256"]}
    assert wapi.post(f"/api/worker/runs/{run}/result", json={**lease, "state": "succeeded",
                                                             "result": result}).status_code == 200
    assert wapi.get(f"/api/runs/{run}/predictions").content == buffer.getvalue()


def test_users_list_the_workers_with_their_devices_a_page_at_a_time(wapi):
    tokens = wapi.services.tokens
    _, user = tokens.create("alice", "user")
    _, worker = tokens.create("box", "worker")
    auth = lambda t: {"Authorization": f"Bearer {t}"}  # noqa: E731
    devices = ["cpu (x86_64, 2 threads)", "cuda:0 (NVIDIA H100 80GB HBM3, CUDA_VISIBLE_DEVICES=1)", "cuda:1 (A100)"]
    ids = [wapi.post("/api/worker/register", headers=auth(worker), json={
        "name": f"w{i}", "host": "gpu-box", "device": d, "torch_version": "2.5"}).json()["id"] for i, d in enumerate(devices)]
    assert wapi.get("/api/workers").status_code == 401
    refused = wapi.get("/api/workers", headers=auth(worker))
    assert refused.status_code == 403  # a worker token reads no user route
    first = wapi.get("/api/workers?limit=2", headers=auth(user)).json()
    assert [(w["id"], w["name"], w["device"]) for w in first["workers"]] == list(zip(ids[:2], ["w0", "w1"], devices[:2]))
    assert first["next_cursor"] == ids[1]
    rest = wapi.get(f"/api/workers?limit=2&cursor={first['next_cursor']}", headers=auth(user)).json()
    assert [w["device"] for w in rest["workers"]] == devices[2:] and rest["next_cursor"] is None
    assert rest["workers"][0]["host"] == "gpu-box" and rest["workers"][0]["last_seen_at"]
    for bad in ("limit=0", "limit=1001", "cursor=-1", f"cursor={2**31}", "limit=x"):
        assert wapi.get(f"/api/workers?{bad}", headers=auth(user)).status_code == 422, bad
    too_long = wapi.post("/api/worker/register", headers=auth(worker), json={"name": "w9", "device": "x" * 101})
    assert too_long.status_code == 422
