"""GET /api/runs/{id}/suggestions and POST /api/comparisons/{id}/relaunch over HTTP (docs/suggest.md).

The suggestions are what a worker sent in the run's result (the server loads no model); they are
written here through the store, as a worker's result would be. Exact status codes and details;
a refused relaunch changes nothing.
"""
from __future__ import annotations

import pytest
from pydantic import ValidationError

from crossview.wire import RunOutcome
from tests.server.rigdata import create_rig, upload_calibration, upload_frames, upload_masks
from tests.server.snapshot import unchanged

TINY = {"preset": "tiny", "iterations": 5, "input_size": 32, "seed": 7}


def suggestion(camera: str, frame: int = 0, score: float = 0.5) -> dict:
    return {"frame": frame, "camera": camera, "score": score, "reason": f"no labeled camera within 90° ({camera})",
            "excess": 0.1, "loose": 0.2, "unsure": 0.3, "nearest_degrees": 90.0}


@pytest.fixture
def rig(api, synth_folder):
    """Every frame and image of the synthetic rig, masks of cam00 and cam01 only."""
    made = create_rig(api, "dome")
    upload_calibration(api, made["id"], synth_folder)
    upload_frames(api, made["id"], synth_folder, ["cam00", "cam01", "cam02", "cam03"], [0, 1])
    upload_masks(api, made["id"], synth_folder, ["cam00", "cam01"], [0, 1])
    return api.get(f"/api/rigs/{made['id']}").json()


@pytest.fixture
def comparison(api, rig):
    reply = api.post("/api/comparisons", json={"rig": "dome", "name": "first", "base_spec": TINY,
                                               "methods": ["no_aug", "cross"], "labeled": [2],
                                               "label_pool": ["cam00", "cam01"]})
    assert reply.status_code == 201, reply.text
    return reply.json()


def finish(api, result: dict | None) -> int:
    """Claim the next queued run and finish it as succeeded with ``result``; its id."""
    worker = api.services.runs.register_worker("w")
    claimed = api.services.runs.claim(worker, lease_seconds=60)
    api.services.runs.finish(claimed.id, worker, claimed.attempt, "succeeded", result=result)
    return claimed.id


def test_suggestions_are_the_workers_ranking_best_first_with_thumbnails(api, comparison):
    ranked = [suggestion("cam02", 1, 0.9), suggestion("cam03", 0, 0.8), suggestion("cam02", 0, 0.4)]
    run = finish(api, {"suggestions": ranked})
    reply = api.get(f"/api/runs/{run}/suggestions", params={"count": 2})
    assert reply.status_code == 200, reply.text
    body = reply.json()
    assert (body["run"], body["comparison_id"], body["labeled_cameras"], body["count"]) == (
        run, comparison["id"], ["cam00", "cam01"], 2)
    assert [(s["camera"], s["frame"], s["score"]) for s in body["suggestions"]] == [("cam02", 1, 0.9), ("cam03", 0, 0.8)]
    assert body["suggestions"][0]["reason"] == "no labeled camera within 90° (cam02)"
    thumbnail = api.get(body["suggestions"][0]["thumbnail_url"])
    assert (thumbnail.status_code, thumbnail.headers["content-type"]) == (200, "image/jpeg")
    image = api.get(body["suggestions"][0]["image_url"])
    assert image.status_code == 200 and image.content.startswith(b"\x89PNG")
    # The default count is 10: all three.
    assert api.get(f"/api/runs/{run}/suggestions").json()["count"] == 3


def test_a_run_not_succeeded_is_409_and_one_without_suggestions_404(api, comparison):
    queued = comparison["runs"][1]["id"]
    reply = api.get(f"/api/runs/{queued}/suggestions")
    assert (reply.status_code, reply.json()) == (409, {"detail": f"run {queued} is queued: suggestions come from a "
                                                                 "succeeded run's final model"})
    run = finish(api, {"metrics": {"iou": 0.5}})
    reply = api.get(f"/api/runs/{run}/suggestions")
    assert (reply.status_code, reply.json()) == (404, {"detail": f"run {run} has no suggestions (its worker ranked "
                                                                 "none: a run trained before suggestions existed, or "
                                                                 "without a checkpoint; `crossview suggest` ranks a "
                                                                 "pulled run folder offline)"})
    reply = api.get("/api/runs/999/suggestions")
    assert (reply.status_code, reply.json()) == (404, {"detail": "run 999 not found"})


def test_count_out_of_bounds_is_422_naming_it(api, comparison):
    run = finish(api, {"suggestions": [suggestion("cam02")]})
    for count in ("0", "101", "-1", "ten", "1.5"):
        reply = api.get(f"/api/runs/{run}/suggestions", params={"count": count})
        assert reply.status_code == 422, count
        assert [d["loc"] for d in reply.json()["detail"]] == [["query", "count"]], count
    assert api.get(f"/api/runs/{run}/suggestions", params={"count": "100"}).status_code == 200


@pytest.mark.parametrize("bad, field", [
    ({"score": 1.5}, "score"), ({"camera": "../x"}, "camera"), ({"frame": -1}, "frame"),
    ({"reason": "x" * 501}, "reason"), ({"extra": 1}, "extra"), ({"nearest_degrees": 200.0}, "nearest_degrees")])
def test_a_result_with_a_bad_suggestion_is_refused_naming_the_field(bad, field):
    with pytest.raises(ValidationError) as caught:
        RunOutcome.model_validate({"suggestions": [{**suggestion("cam02"), **bad}]})
    assert caught.value.errors()[0]["loc"][:3] == ("suggestions", 0, field)
    with pytest.raises(ValidationError):
        RunOutcome.model_validate({"suggestions": [suggestion("cam02")] * 101})


def test_relaunch_adds_the_new_masks_cameras_on_the_latest_manifest(api, rig, comparison, synth_folder):
    cid = comparison["id"]
    with unchanged(api.services):
        reply = api.post(f"/api/comparisons/{cid}/relaunch", json={})
    assert (reply.status_code, reply.json()) == (409, {"detail": f"comparison {cid}: rig 'dome' has no mask added since "
                                                                 f"manifest version {rig['manifest']['version']} "
                                                                 "(upload the new masks first, or name add_labeled)"})
    with unchanged(api.services):
        reply = api.post(f"/api/comparisons/{cid}/relaunch", json={"add_labeled": ["cam02"]})
    assert reply.status_code == 422
    assert {d["msg"] for d in reply.json()["detail"]} == {
        f"labeled_cameras: cameras ['cam02'] have no mask in the run's frames of manifest version "
        f"{rig['manifest']['version']}"}
    # The suggested view's mask arrives: a new manifest version.
    upload_masks(api, rig["id"], synth_folder, ["cam02"], [1])
    latest = api.get(f"/api/rigs/{rig['id']}").json()["manifest"]
    assert latest["version"] > rig["manifest"]["version"]
    reply = api.post(f"/api/comparisons/{cid}/relaunch", json={})
    assert reply.status_code == 201, reply.text
    again = reply.json()
    assert (again["name"], again["methods"], again["labeled"]) == ("first + cam02", ["no_aug", "cross"], [3])
    assert (again["manifest_hash"], again["manifest_version"]) == (latest["hash"], latest["version"])
    assert again["base_spec"] == comparison["base_spec"]
    assert [(r["method"], r["labeled_cameras"]) for r in again["runs"]] == [
        ("no_aug", ["cam00", "cam01", "cam02"]), ("cross", ["cam00", "cam01", "cam02"])]
    spec = api.get(f"/api/runs/{again['runs'][0]['id']}").json()["spec"]
    assert (spec["seed"], spec["iterations"], spec["preset"]) == (7, 5, "tiny")
    # The old comparison keeps its manifest and labels.
    old = api.get(f"/api/comparisons/{cid}").json()
    assert old["manifest_hash"] == rig["manifest"]["hash"]
    assert [r["labeled_cameras"] for r in old["runs"]] == [["cam00", "cam01"]] * 2


def test_relaunch_refusals_change_nothing(api, rig, comparison):
    cid = comparison["id"]
    cases = [
        (999, {"add_labeled": ["cam02"]}, 404, {"detail": "comparison 999 not found"}),
        (cid, {"add_labeled": ["cam00"]}, 409, {"detail": f"comparison {cid}: cameras ['cam00'] are labeled in every "
                                                          "run already; nothing to add"}),
        (cid, {"add_labeled": ["cam09"]}, 422, None),
        (cid, {"add_labeled": ["cam02", "cam02"]}, 422, None),
        (cid, {"add_labeled": []}, 422, None),
        (cid, {"add_labeled": ["../etc"]}, 422, None),
        (cid, {"labels": ["cam02"]}, 422, None),
    ]
    for target, body, code, detail in cases:
        with unchanged(api.services):
            reply = api.post(f"/api/comparisons/{target}/relaunch", json=body)
        assert reply.status_code == code, (body, reply.text)
        if detail is not None:
            assert reply.json() == detail
    reply = api.post(f"/api/comparisons/{cid}/relaunch", json={"add_labeled": ["cam02", "cam02"]})
    assert [d["msg"] for d in reply.json()["detail"]] == ["add_labeled: lists a camera twice"]
    reply = api.post(f"/api/comparisons/{cid}/relaunch", json={"add_labeled": ["cam09"]})
    assert [d["msg"] for d in reply.json()["detail"]] == [
        "labeled_cameras: cameras ['cam09'] are not in the rig ['cam00', 'cam01', 'cam02', 'cam03']"] * 2


def test_crossview_suggest_with_a_server_prints_the_runs_suggestions_or_the_refusal(api, comparison):
    import json
    import os
    import subprocess
    import sys

    def crossview(*args):
        return subprocess.run([sys.executable, "-m", "crossview", "suggest", *args, "--server", api.server.url],
                              capture_output=True, text=True, timeout=300,
                              env={**os.environ, "CROSSVIEW_TOKEN": "", "OMP_NUM_THREADS": "1"})

    queued = comparison["runs"][1]["id"]
    run = finish(api, {"suggestions": [suggestion("cam02", 1, 0.9), suggestion("cam03", 0, 0.8)]})
    done = crossview(str(run), "--count", "1", "--json")
    assert done.returncode == 0, done.stderr
    want = api.get(f"/api/runs/{run}/suggestions", params={"count": 1}).json()["suggestions"]
    assert json.loads(done.stdout) == {"suggestions": want} and len(want) == 1
    table = crossview(str(run)).stdout.splitlines()
    assert [line.split()[:3] for line in table] == [["frame", "camera", "score"], ["1", "cam02", "0.900"],
                                                    ["0", "cam03", "0.800"]]
    refused = crossview(str(queued))
    assert (refused.returncode, refused.stderr.strip()) == (
        1, f"crossview suggest: error: read run {queued}'s suggestions: the server answered 409: run {queued} is "
           "queued: suggestions come from a succeeded run's final model")
