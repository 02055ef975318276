"""Comparisons over HTTP: the grid drawn as ``crossview compare`` draws it, every cell validated
before any run exists, Table 1 filled in as runs finish; a refused request changes nothing."""
from __future__ import annotations

import pytest

from tests.server.holder import Holder
from tests.server.rigdata import create_rig, loaded_rig, rig_json, upload_calibration, upload_frames, upload_masks
from tests.server.snapshot import unchanged

TINY = {"preset": "tiny", "iterations": 5, "input_size": 32}


@pytest.fixture
def rig(api, synth_folder):
    return loaded_rig(api, synth_folder)


def post(api, **body):
    return api.post("/api/comparisons", json={"rig": "dome", "base_spec": TINY, **body})


def test_a_comparison_queues_one_run_per_cell_on_the_current_manifest(api, rig, synth_folder):
    from crossview.compare import grid_specs, label_pool
    from crossview.train.spec import ExperimentSpec

    reply = post(api, name="first", methods=["no_aug", "cross"], labeled=[1, 2])
    assert reply.status_code == 201, reply.text
    comparison = reply.json()
    assert (comparison["name"], comparison["methods"], comparison["labeled"]) == ("first", ["no_aug", "cross"], [1, 2])
    assert (comparison["manifest_hash"], comparison["manifest_version"]) == (rig["manifest"]["hash"],
                                                                            rig["manifest"]["version"])
    assert comparison["states"] == {"queued": 4} and comparison["finished"] is False
    runs = comparison["runs"]
    assert [(r["method"], r["labeled"]) for r in runs] == [("no_aug", 1), ("cross", 1), ("no_aug", 2), ("cross", 2)]
    assert {r["manifest_hash"] for r in runs} == {rig["manifest"]["hash"]}
    # The same labeled cameras as the local grid of `crossview compare` (nested, one seeded draw).
    names = [c["name"] for c in rig_json(synth_folder)["cameras"]]
    local = grid_specs(ExperimentSpec(rig="x", labeled_count=1, **TINY), names, ["no_aug", "cross"], [1, 2],
                       label_pool(names, "half"))
    assert [r["labeled_cameras"] for r in runs] == [s.labeled_cameras for s in local]
    full = api.get(f"/api/runs/{runs[3]['id']}").json()
    want = {**local[3].model_dump(mode="json"), "rig": str(rig["id"])}
    assert full["spec"] == want
    assert api.get(f"/api/comparisons/{comparison['id']}").json() == comparison
    listed = api.get("/api/comparisons").json()
    assert (listed["comparisons"], listed["next_cursor"]) == ([comparison], None)


def test_explicit_cells_name_their_labeled_cameras(api, rig):
    reply = post(api, cells=[{"method": "cross", "labeled_cameras": ["cam01", "cam03"]},
                             {"method": "prior", "labeled_cameras": ["cam02"]}])
    assert reply.status_code == 201, reply.text
    body = reply.json()
    assert (body["methods"], body["labeled"]) == (["cross", "prior"], [1, 2])
    assert [(r["method"], r["labeled_cameras"]) for r in body["runs"]] == [("cross", ["cam01", "cam03"]),
                                                                         ("prior", ["cam02"])]


def _spec_error(loc, msg):
    return [{"loc": ["body", *loc], "msg": msg, "type": "spec"}]


def _error(loc, msg):
    return [{"loc": ["body", *loc], "msg": msg, "type": "value_error"}]


@pytest.mark.parametrize("body, detail", [
    ({"base_spec": {**TINY, "lr": -1}, "labeled": [1]},
     _spec_error(["base_spec", "lr"], "spec field 'lr': Input should be greater than 0")),
    ({"base_spec": {**TINY, "colour": "red"}, "labeled": [1]},
     _spec_error(["base_spec", "colour"], "spec field 'colour': Extra inputs are not permitted")),
    ({"base_spec": {**TINY, "method": "cross"}, "labeled": [1]},
     _error(["base_spec", "method"], "base_spec.method: set by the comparison per cell (methods, labeled, "
                                     "label_pool, cells), not by the base spec")),
    ({"base_spec": {**TINY, "frames": [0, 7]}, "methods": ["cross"], "labeled": [1]},
     _error(["base_spec", "frames"], "spec field 'frames': frames [7] are not in manifest version 4 (frames [0, 1])")),
    # One bad cell of three: nothing is created.
    ({"methods": ["cross"], "labeled": [1, 2, 3]},
     _error(["labeled", 2], "labeled: 3 labeled views requested but the label pool has 2 cameras")),
    ({"cells": [{"method": "cross", "labeled_cameras": ["cam00"]},
                {"method": "cross", "labeled_cameras": ["cam00", "cam99"]}]},
     _error(["cells", 1, "labeled_cameras"],
            "labeled_cameras: cameras ['cam99'] are not in the rig ['cam00', 'cam01', 'cam02', 'cam03']")),
    ({"cells": [{"method": "cross", "labeled_cameras": ["cam00"]},
                {"method": "cross", "labeled_cameras": ["cam00", "cam00"]}]},
     _spec_error(["cells", 1, "labeled_cameras"], "spec field 'labeled_cameras': Value error, camera names must "
                                                  "be distinct")),
    ({"cells": [{"method": "cross", "labeled_cameras": ["cam00"]},
                {"method": "cross", "labeled_cameras": ["cam01"]}]},
     _error(["cells", 1], "cells: a second cross cell with 1 labeled views (the first is cells.0); Table 1 has one "
                          "cell per method and count")),
    ({"labeled": [1], "label_pool": ["cam00", "cam42"]},
     _error(["label_pool"], "label_pool: cameras ['cam42'] are not in the rig ['cam00', 'cam01', 'cam02', 'cam03']")),
])
def test_a_bad_field_or_one_bad_cell_creates_nothing(api, rig, body, detail):
    with unchanged(api.services):
        reply = api.post("/api/comparisons", json={"rig": "dome", "base_spec": TINY, **body})
    assert (reply.status_code, reply.json()) == (422, {"detail": detail})


@pytest.mark.parametrize("body, fragment", [
    ({"labeled": [1], "cells": [{"method": "cross", "labeled_cameras": ["cam00"]}]},
     "give exactly one of 'labeled' (counts, with 'methods') and 'cells'"),
    ({}, "give exactly one of 'labeled' (counts, with 'methods') and 'cells'"),
    ({"labeled": [1, 1]}, "'labeled' lists a value twice"),
    ({"labeled": [0]}, "Input should be greater than or equal to 1"),
    ({"labeled": [1], "methods": ["dance"]}, "Input should be 'no_aug', 'prior' or 'cross'"),
])
def test_malformed_bodies_answer_422_and_create_nothing(api, rig, body, fragment):
    with unchanged(api.services):
        reply = api.post("/api/comparisons", json={"rig": "dome", **body})
    assert reply.status_code == 422
    assert fragment in " ".join(item["msg"] for item in reply.json()["detail"])


def test_labeled_cameras_need_masks_and_the_rig_needs_cameras(api, synth_folder):
    bare = create_rig(api, "bare")
    with unchanged(api.services):
        reply = api.post("/api/comparisons", json={"rig": "bare", "labeled": [1]})
    assert (reply.status_code, reply.json()["detail"]) == (422, _error(
        ["rig"], "rig 'bare' has no cameras in manifest version 1 (upload a calibration first)"))
    upload_calibration(api, bare["id"], synth_folder)
    upload_frames(api, bare["id"], synth_folder, ["cam00", "cam01"], [0])
    upload_masks(api, bare["id"], synth_folder, ["cam00"], [0])
    with unchanged(api.services):
        reply = api.post("/api/comparisons", json={"rig": "bare", "cells": [
            {"method": "cross", "labeled_cameras": ["cam00"]}, {"method": "cross", "labeled_cameras": ["cam00", "cam01"]}]})
    assert (reply.status_code, reply.json()["detail"]) == (422, _error(
        ["cells", 1, "labeled_cameras"], "labeled_cameras: cameras ['cam01'] have no mask in the run's frames of "
                                         "manifest version 4"))
    with unchanged(api.services):
        reply = api.post("/api/comparisons", json={"rig": "nope", "labeled": [1]})
    assert (reply.status_code, reply.json()) == (404, {"detail": "rig 'nope' not found"})
    for path in ("/api/comparisons/7", "/api/comparisons/7/results", "/api/comparisons/7/results.png"):
        reply = api.get(path)
        assert (reply.status_code, reply.json()) == (404, {"detail": "comparison 7 not found"})


def test_a_rig_edited_after_launch_leaves_the_runs_on_their_manifest(api, rig):
    comparison = post(api, methods=["cross"], labeled=[1]).json()
    launched = rig["manifest"]["hash"]
    assert api.delete(f"/api/rigs/{rig['id']}/masks/cam00/0").status_code == 200
    edited = api.get(f"/api/rigs/{rig['id']}").json()["manifest"]
    assert edited["hash"] != launched
    run = api.get(f"/api/runs/{comparison['runs'][0]['id']}").json()
    assert run["manifest_hash"] == launched
    # What a worker fetches for the run is still the manifest it was launched on, mask included.
    old = api.get(f"/api/manifests/{run['manifest_hash']}").json()
    assert ("cam00", 0) in {(m["camera"], m["frame"]) for m in old["masks"]}
    assert api.get(f"/api/comparisons/{comparison['id']}").json()["manifest_hash"] == launched


def _finish(services, run_id, iou, pixel_acc, per_camera=None):
    worker = services.runs.register_worker("w")
    claimed = services.runs.claim(worker, lease_seconds=60)
    assert claimed.id == run_id
    services.runs.finish(run_id, worker, claimed.attempt, "succeeded", result={
        "metrics": {"iou": iou, "pixel_acc": pixel_acc, "iou_full": iou, "pixel_acc_full": pixel_acc, "views": 2},
        "per_camera": per_camera or {}})


def test_results_fill_table_1_as_runs_finish(api, rig):
    from crossview.compare import format_table

    comparison = post(api, methods=["no_aug", "cross"], labeled=[1, 2]).json()
    ids = {(r["method"], r["labeled"]): r["id"] for r in comparison["runs"]}
    empty = api.get(f"/api/comparisons/{comparison['id']}/results").json()
    assert empty["complete"] is False
    assert empty["rows"] == [{"method": "no_aug", "iou": [None, None], "pixel_acc": [None, None]},
                             {"method": "cross", "iou": [None, None], "pixel_acc": [None, None]}]
    # Runs are claimed oldest first: no_aug-L1 first.
    _finish(api.services, ids[("no_aug", 1)], 0.5, 0.9,
            {"cam01": {"iou": 0.4, "pixel_acc": 0.8, "iou_full": 0.41, "pixel_acc_full": 0.81, "views": 1}})
    _finish(api.services, ids[("cross", 1)], 0.625, 0.95)
    partial = api.get(f"/api/comparisons/{comparison['id']}/results").json()
    assert partial["rows"] == [{"method": "no_aug", "iou": [0.5, None], "pixel_acc": [0.9, None]},
                               {"method": "cross", "iou": [0.625, None], "pixel_acc": [0.95, None]}]
    cell = next(c for c in partial["cells"] if c["run"] == ids[("no_aug", 1)])
    assert cell["per_camera"] == {"cam01": {"iou": 0.4, "pixel_acc": 0.8, "iou_full": 0.41, "pixel_acc_full": 0.81,
                                            "views": 1}}
    assert [c["state"] for c in partial["cells"]] == ["succeeded", "succeeded", "queued", "queued"]
    rows = [{"method": "no_aug", "labeled": 1, "iou": 0.5, "pixel_acc": 0.9},
            {"method": "cross", "labeled": 1, "iou": 0.625, "pixel_acc": 0.95}]
    assert partial["table"] == format_table(rows, ["no_aug", "cross"], [1, 2])
    _finish(api.services, ids[("no_aug", 2)], 0.55, 0.91)
    _finish(api.services, ids[("cross", 2)], 0.7, 0.96)
    done = api.get(f"/api/comparisons/{comparison['id']}/results").json()
    assert done["complete"] is True and done["rows"][1] == {"method": "cross", "iou": [0.625, 0.7],
                                                            "pixel_acc": [0.95, 0.96]}
    assert api.get(f"/api/comparisons/{comparison['id']}").json()["finished"] is True
    png = api.get(f"/api/comparisons/{comparison['id']}/results.png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    import cv2
    import numpy as np

    picture = cv2.imdecode(np.frombuffer(png.content, np.uint8), cv2.IMREAD_COLOR)
    assert picture is not None and picture.shape[1] > 400


def test_a_worker_token_cannot_create_or_read_comparisons(api, rig):
    _, secret = api.services.tokens.create("gpu-1", "worker")
    headers = {"Authorization": f"Bearer {secret}"}
    with unchanged(api.services):
        reply = api.post("/api/comparisons", json={"rig": "dome", "labeled": [1]}, headers=headers)
    assert (reply.status_code, reply.json()) == (403, {"detail": "a worker token reaches only the worker endpoints"})
    with unchanged(api.services):
        reply = api.post("/api/comparisons", json={"rig": "dome", "labeled": [1]})
    assert reply.status_code == 401
    assert api.get("/api/comparisons", headers=headers).status_code == 403


def test_a_rig_id_past_the_integer_range_is_refused(api):
    """422 naming the field, as every id out of range (issue 20 point 7, docs/security/bounds.md; it
    was 404 before ids were bounded where they are parsed, and a SQLite overflow before that)."""
    huge = "9" * 30
    msg = f"Value error, a rig id is 1 to 2147483647, got '{huge}'"
    for reply, loc in ((api.post("/api/comparisons", json={"rig": huge, "labeled": [1]}), ["body", "rig"]),
                       (api.get(f"/api/rigs/{huge}"), ["path", "rig"])):
        assert reply.status_code == 422
        assert [(e["loc"], e["msg"]) for e in reply.json()["detail"]] == [(loc, msg)]


def test_two_bad_spec_fields_answer_one_entry_each_at_its_field(api, rig):
    with unchanged(api.services):
        reply = post(api, base_spec={**TINY, "lambda_s": -1, "iterations": 0}, labeled=[1])
    assert (reply.status_code, reply.json()) == (422, {"detail": [
        *_spec_error(["base_spec", "lambda_s"], "spec field 'lambda_s': Input should be greater than or equal to 0"),
        *_spec_error(["base_spec", "iterations"], "spec field 'iterations': Input should be greater than 0")]})
    # In a cell as well: each problem at the cell's own field.
    with unchanged(api.services):
        reply = post(api, base_spec={**TINY, "lambda_p": -1, "seed": "x"}, labeled=[1])
    assert (reply.status_code, [d["loc"] for d in reply.json()["detail"]]) == (
        422, [["body", "base_spec", "lambda_p"], ["body", "base_spec", "seed"]])


def test_the_metrics_of_every_run_of_a_comparison_in_one_request(api, rig):
    comparison = post(api, methods=["no_aug", "cross"], labeled=[1, 2]).json()
    ids = [r["id"] for r in comparison["runs"]]
    holders = [Holder(api.services, f"w{k}") for k in range(3)]  # claim ids[0], ids[1], ids[2]: writers
    assert [h.run for h in holders] == ids[:3]
    holders[0].metrics([("loss/total", i, 1.0 / (1 + i)) for i in range(1000)]
                       + [("metric/iou", i, 0.1 * i / 200) for i in range(0, 1000, 200)] + [("lr", 0, 0.001)])
    holders[2].metrics([("loss/total", i, 2.0) for i in range(5)])
    path = f"/api/comparisons/{comparison['id']}/metrics"
    reply = api.get(path, params={"names": "loss/total,metric/iou", "max_points": 50})
    assert reply.status_code == 200
    body = reply.json()
    assert (body["comparison"], body["max_points"], [r["run"] for r in body["runs"]]) == (comparison["id"], 50, ids)
    # Each run's series are exactly what /api/runs/{run}/metrics answers for it.
    for entry in body["runs"]:
        alone = api.get(f"/api/runs/{entry['run']}/metrics", params={"names": "loss/total,metric/iou",
                                                                     "max_points": 50}).json()
        assert entry == alone
    first = body["runs"][0]["series"]
    assert [(s["name"], s["count"], s["downsampled"], len(s["iteration"])) for s in first] == [
        ("loss/total", 1000, True, 50), ("metric/iou", 5, False, 5)]
    assert body["runs"][1]["series"] == [] and body["runs"][3]["series"] == []
    # Only some runs; every name by default.
    some = api.get(path, params={"runs": f"{ids[2]},{ids[0]}"}).json()
    assert [r["run"] for r in some["runs"]] == [ids[0], ids[2]]
    assert [s["name"] for s in some["runs"][0]["series"]] == ["loss/total", "lr", "metric/iou"]
    assert some["runs"][1]["series"][0]["value"] == [2.0] * 5
    missing = api.get("/api/comparisons/999/metrics")
    assert (missing.status_code, missing.json()) == (404, {"detail": "comparison 999 not found"})
    stranger = api.get(path, params={"runs": f"{ids[0]},999"})
    assert (stranger.status_code, stranger.json()) == (422, {"detail": [
        {"loc": ["query", "runs"], "type": "value_error", "msg": f"runs [999] are not in comparison "
                                                                 f"{comparison['id']}"}]})
    for bad in ({"runs": "two"}, {"runs": "0"}, {"max_points": 0}, {"max_points": 2001}):
        reply = api.get(path, params=bad)
        assert (reply.status_code, reply.json()["detail"][0]["loc"]) == (422, ["query", next(iter(bad))]), bad
