"""Issue 20, point 4: one bad worker result never breaks the run list (docs/security/results.md).

- A worker's result is typed (``crossview/wire.py``, ``RunOutcome``): known keys only, finite
  numbers in their ranges, sha256 hashes as 64 hex digits, camera and metric names by the names
  rule, bounded lists and maps. Anything else answers 422 naming the field, and the store is as
  it was: the run still running, its lease with the worker, which may then send a good result.
- A row stored before results were typed (written here straight into the database, as an older
  server would have stored it) makes no read fail: the run list, the run, the comparison, its
  Table 1 and its plot answer 200; that run shows ``result: null`` and ``result_error`` saying
  why; the other runs are served as before.

A real uvicorn on loopback (the ``api`` fixture), on SQLite and Postgres.
"""
from __future__ import annotations

import json

import pytest
from sqlalchemy import update

from crossview.server.store.models import Run
from tests.server.rigdata import loaded_rig
from tests.server.snapshot import unchanged

TINY = {"preset": "tiny", "iterations": 5, "input_size": 32}
SHA = "ab" * 32
SCORES = {"iou": 0.5, "pixel_acc": 0.9, "iou_full": 0.4, "pixel_acc_full": 0.8, "views": 2}
# The shape worker/training.py's run_summary sends.
GOOD = {"run_id": 1, "method": "no_aug", "labeled_cameras": ["cam00"], "iterations": 5, "cancelled": False,
        "metrics": SCORES, "per_camera": {"cam01": SCORES, "cam02": SCORES},
        "seconds_per_iteration": 0.01, "transfer_forward_share": 0.0, "wall_seconds": 1.5,
        "final_losses": {"iteration": 5, "loss/labeled": 0.3, "loss/total": 0.3, "lr": 0.001},
        "attempt": 1, "fetch_seconds": 0.1, "finish_seconds": 0.2, "server_write_seconds": 0.05,
        "upload_wait_seconds": 0.0, "predictions_sha256": SHA}


@pytest.fixture
def rig(api, synth_folder):
    return loaded_rig(api, synth_folder)


def comparison_of_two(api) -> tuple[int, list[int]]:
    reply = api.post("/api/comparisons", json={"rig": "dome", "base_spec": TINY, "methods": ["no_aug"],
                                               "labeled": [1, 2]})
    assert reply.status_code == 201, reply.text
    body = reply.json()
    return body["id"], [r["id"] for r in body["runs"]]


def claimed(api) -> dict:
    """A registered worker that claimed the oldest queued run: its lease body and the run."""
    worker = api.post("/api/worker/register", json={"name": "w"}).json()["id"]
    claim = api.post("/api/worker/claim", json={"worker": worker}).json()
    return {"worker": worker, "attempt": claim["attempt"]}, claim["run"]


def post_result(api, run: int, lease: dict, result) -> "httpx.Response":  # noqa: F821
    # NaN and Infinity are what Python's json writes for non-finite floats (httpx's json= too).
    body = json.dumps({**lease, "state": "succeeded", "result": result})
    return api.post(f"/api/worker/runs/{run}/result", content=body, headers={"content-type": "application/json"})


NAN, INF = float("nan"), float("inf")
BAD_RESULTS = [
    # (result, the field's location under body.result, the start of pydantic's message)
    ({"metrics": {"iou": "not-a-number"}}, ["metrics", "iou"], "Input should be a valid number"),
    ({"metrics": {"iou": NAN}}, ["metrics", "iou"], "Input should be a finite number"),
    ({"metrics": {"iou": 1.5}}, ["metrics", "iou"], "Input should be less than or equal to 1"),
    ({"metrics": {"views": -1}}, ["metrics", "views"], "Input should be greater than or equal to 0"),
    ({"metrics": {"iou": 0.5, "dice": 0.5}}, ["metrics", "dice"], "Extra inputs are not permitted"),
    ({"final_losses": {"loss/total": INF}}, ["final_losses", "loss/total"], "Input should be a finite number"),
    ({"wall_seconds": -INF}, ["wall_seconds"], "Input should be a finite number"),
    ({"predictions_sha256": "../../crossview.db"}, ["predictions_sha256"], "String should match pattern"),
    ({"predictions_sha256": SHA.upper()}, ["predictions_sha256"], "String should match pattern"),
    ({"per_camera": {"../cam": SCORES}}, ["per_camera", "../cam", "[key]"], "Value error, '../cam' is not a name"),
    ({"final_losses": {"loss//total": 1.0}}, ["final_losses", "loss//total", "[key]"],
     "Value error, 'loss//total' is not a metric name"),
    ({"labeled_cameras": ["cam00"] * 1001}, ["labeled_cameras"], "List should have at most 1000 items"),
    ({"run_id": 2**63}, ["run_id"], "Input should be less than or equal to"),
    ({"cancelled": "no"}, ["cancelled"], "Input should be a valid boolean"),
    ({"notes": "hello"}, ["notes"], "Extra inputs are not permitted"),
    ([1, 2], [], "Input should be a valid dictionary"),
]


@pytest.mark.parametrize("result, loc, message", BAD_RESULTS, ids=[str(i) for i in range(len(BAD_RESULTS))])
def test_a_bad_result_is_refused_naming_its_field_and_the_run_stays_running(api, result, loc, message):
    from tests.worker.service import queue_runs
    from tests.server.rigdata import create_rig

    rig = create_rig(api)
    manifest = api.services.rigs.manifest(rig["id"])
    run = queue_runs(api.services, {"id": rig["id"], "manifest": manifest}, [("no_aug", ["cam00"])])[0]
    lease, claimed_run = claimed(api)
    assert claimed_run == run
    before = api.services.runs.get(run)
    with unchanged(api.services):
        reply = post_result(api, run, lease, result)
    assert reply.status_code == 422, reply.text
    errors = reply.json()["detail"]
    assert [e["loc"] for e in errors][:1] == [["body", "result", *loc]], errors
    assert errors[0]["msg"].startswith(message), errors
    after = api.services.runs.get(run)
    assert (after.state, after.attempt, after.lease_owner, after.result) == ("running", 1, lease["worker"], None)
    assert after == before
    # The worker still holds its lease: a good result then ends the run, stored as it was sent.
    assert api.post(f"/api/worker/runs/{run}/heartbeat", json=lease).json()["state"] == "running"
    good = post_result(api, run, lease, GOOD)
    assert (good.status_code, good.json()) == (200, {"run": run, "state": "succeeded"})
    assert api.services.runs.get(run).result == GOOD


def test_a_failed_run_s_result_is_typed_too(api):
    from tests.server.rigdata import create_rig
    from tests.worker.service import queue_runs

    rig = create_rig(api)
    manifest = api.services.rigs.manifest(rig["id"])
    run = queue_runs(api.services, {"id": rig["id"], "manifest": manifest}, [("no_aug", ["cam00"])])[0]
    lease, _ = claimed(api)
    with unchanged(api.services):
        reply = api.post(f"/api/worker/runs/{run}/result", json={**lease, "state": "failed", "error": "boom",
                                                                 "result": {"metrics": {"iou": "x"}}})
    assert reply.status_code == 422
    assert reply.json()["detail"][0]["loc"] == ["body", "result", "metrics", "iou"]


STORED_BAD = [
    # (what an older server stored, the start of result_error)
    ({"metrics": {"iou": "not-a-number"}}, "the stored result is unreadable: metrics.iou: Input should be a valid "
                                           "number"),
    ({"metrics": "high"}, "the stored result is unreadable: metrics: Input should be a valid dictionary"),
    ({"predictions_sha256": "../../crossview.db", "metrics": SCORES},
     "the stored result is unreadable: predictions_sha256: String should match pattern"),
    ({"per_camera": {"cam01": {"iou": [1]}}}, "the stored result is unreadable: per_camera.cam01.iou: Input should "
                                              "be a valid number"),
    ([1, 2], "the stored result is unreadable: Input should be a valid dictionary"),
    ("done", "the stored result is unreadable: Input should be a valid dictionary"),
]


@pytest.mark.parametrize("stored, why", STORED_BAD, ids=[str(i) for i in range(len(STORED_BAD))])
def test_a_stored_unreadable_result_breaks_no_read(api, rig, stored, why):
    comparison, (good, bad) = comparison_of_two(api)
    for run in (good, bad):
        lease, claimed_run = claimed(api)
        assert claimed_run == run
        assert post_result(api, run, lease, {**GOOD, "run_id": run}).status_code == 200
    # As a server before typed results would have stored it.
    with api.services.db.write() as s:
        s.execute(update(Run).where(Run.id == bad).values(result=stored))

    listing = api.get("/api/runs")
    assert listing.status_code == 200, listing.text
    rows = {r["id"]: r for r in listing.json()["runs"]}
    assert (rows[good]["iou"], rows[good]["pixel_acc"], rows[good]["result_error"]) == (0.5, 0.9, None)
    assert (rows[bad]["iou"], rows[bad]["pixel_acc"]) == (None, None)
    assert rows[bad]["result_error"].startswith(why), rows[bad]["result_error"]
    assert rows[bad]["state"] == "succeeded"

    one = api.get(f"/api/runs/{bad}")
    assert one.status_code == 200, one.text
    assert one.json()["result"] is None and one.json()["result_error"].startswith(why)
    fine = api.get(f"/api/runs/{good}").json()
    assert (fine["result"], fine["result_error"]) == ({**GOOD, "run_id": good}, None)

    shown = api.get(f"/api/comparisons/{comparison}")
    assert shown.status_code == 200, shown.text
    by_id = {r["id"]: r for r in shown.json()["runs"]}
    assert by_id[good]["iou"] == 0.5 and by_id[bad]["iou"] is None and by_id[bad]["result_error"].startswith(why)
    assert api.get("/api/comparisons").status_code == 200

    table = api.get(f"/api/comparisons/{comparison}/results")
    assert table.status_code == 200, table.text
    cells = {c["run"]: c for c in table.json()["cells"]}
    assert (cells[good]["iou"], cells[good]["result_error"]) == (0.5, None)
    assert set(cells[good]["per_camera"]) == {"cam01", "cam02"}
    assert (cells[bad]["iou"], cells[bad]["per_camera"]) == (None, {})
    assert cells[bad]["result_error"].startswith(why)
    assert table.json()["rows"] == [{"method": "no_aug", "iou": [0.5, None], "pixel_acc": [0.9, None]}]
    plot = api.get(f"/api/comparisons/{comparison}/results.png")
    assert plot.status_code == 200 and plot.content.startswith(b"\x89PNG")

    # What the unreadable result names is never looked up: no predictions for it.
    predictions = api.get(f"/api/runs/{bad}/predictions")
    assert predictions.status_code == 404, predictions.text
