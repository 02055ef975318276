"""The "Label next" panel (web/static/js/suggest.js) on the run and rig pages, in Chromium against a
real server: the suggested views with their thumbnails and reasons, whether each has a mask yet,
and the one button that relaunches the comparison once a suggested mask is uploaded.

The run's result (with its suggestions) is posted through the worker protocol, as a worker
would send it; tests/worker/test_suggest_relaunch.py trains the same path with a real worker."""
from __future__ import annotations

from tests.server.rigdata import upload_masks
from tests.web.conftest import shot
from tests.web.test_scale import synth_and_upload


def suggestion(camera: str, score: float, reason: str) -> dict:
    return {"frame": 0, "camera": camera, "score": score, "reason": reason, "excess": 0.3, "loose": 0.2,
            "unsure": 0.4, "nearest_degrees": 90.0}


SUGGESTED = [suggestion("cam02", 0.9, "no labeled camera within 90°; 31% of the prediction lies outside the "
                                      "labeled views' hull"),
             suggestion("cam03", 0.7, "the model is unsure (40%) where the subject can be")]


def finished_run(api, folder) -> tuple[dict, dict]:
    """A rig with masks of cam00 and cam01 only, a no_aug comparison on them, its run succeeded
    with SUGGESTED in its result."""
    rig = synth_and_upload(api, folder, "ring", cameras=4, frames=1, size="32x24")
    for camera in ("cam02", "cam03"):
        assert api.delete(f"/api/rigs/{rig['id']}/masks/{camera}/0").status_code == 200
    reply = api.post("/api/comparisons", json={"rig": str(rig["id"]), "name": "label-next", "methods": ["no_aug"],
                                               "labeled": [2], "label_pool": ["cam00", "cam01"],
                                               "base_spec": {"preset": "tiny", "iterations": 10, "input_size": 32}})
    assert reply.status_code == 201, reply.text[:1000]
    comparison = reply.json()
    worker = api.post("/api/worker/register", json={"name": "label-next-test"}).json()["id"]
    claim = api.post("/api/worker/claim", json={"worker": worker}).json()
    result = {"metrics": {"iou": 0.5}, "labeled_cameras": ["cam00", "cam01"], "suggestions": SUGGESTED}
    reply = api.post(f"/api/worker/runs/{claim['run']}/result",
                     json={"worker": worker, "attempt": claim["attempt"], "state": "succeeded", "result": result})
    assert reply.status_code == 200, reply.text
    return rig, comparison


def items(page) -> list[dict]:
    return page.eval_on_selector_all("#label-next .label-next-item", """els => els.map(el => ({
        camera: el.dataset.camera, frame: el.dataset.frame,
        reason: el.querySelector('.label-next-reason').textContent,
        masked: !!el.querySelector('.label-next-masked'),
        thumbnail: el.querySelector('img').complete && el.querySelector('img').naturalWidth > 0}))""")


def test_label_next_lists_the_suggestions_and_relaunches_with_the_uploaded_mask(service, page, tmp_path):
    folder = tmp_path / "rig"
    rig, comparison = finished_run(service.api, folder)
    run = comparison["runs"][0]["id"]

    # The rig page: its latest comparison's succeeded run suggests.
    page.goto(f"{service.url}/#/rigs/{rig['id']}")
    page.wait_for_selector("#label-next[data-loaded]", timeout=60_000)
    page.wait_for_function("() => [...document.querySelectorAll('#label-next img')].every(i => i.naturalWidth > 0)")
    shown = items(page)
    assert [(i["camera"], i["frame"], i["reason"]) for i in shown] == [("cam02", "0", SUGGESTED[0]["reason"]),
                                                                       ("cam03", "0", SUGGESTED[1]["reason"])]
    assert all(i["thumbnail"] and not i["masked"] for i in shown)
    launch = page.locator("#label-next-launch")
    assert launch.is_disabled()
    shot(page, "label-next-rig-page")

    # The run page, after the top suggestion's mask is uploaded: the button launches once.
    upload_masks(service.api, rig["id"], folder, ["cam02"], [0])
    page.goto(f"{service.url}/#/runs/{run}")
    page.wait_for_selector("#label-next[data-loaded]", timeout=60_000)
    assert [(i["camera"], i["masked"]) for i in items(page)] == [("cam02", True), ("cam03", False)]
    assert launch.inner_text() == f"Launch comparison #{comparison['id']} again with 1 more labeled"
    launch.click()
    page.wait_for_selector("#label-next-result a", timeout=30_000)
    shot(page, "label-next-run-page")
    text = page.locator("#label-next-result").inner_text()
    listed = service.api.get(f"/api/comparisons?rig={rig['id']}").json()["comparisons"]
    assert len(listed) == 2
    again = max(listed, key=lambda c: c["id"])
    latest = service.api.get(f"/api/rigs/{rig['id']}").json()["manifest"]
    assert text == f"Launched comparison #{again['id']} (1 run on manifest v{latest['version']})"
    assert [(r["method"], r["labeled_cameras"]) for r in again["runs"]] == [("no_aug", ["cam00", "cam01", "cam02"])]
    assert again["manifest_hash"] == latest["hash"] and launch.is_disabled()


def test_a_run_that_has_not_succeeded_says_why_it_has_no_suggestions(service, page):
    # The first test's rig ("scale": this module's server holds one).
    (rig,) = [r for r in service.api.get("/api/rigs").json() if r["name"] == "scale"]
    reply = service.api.post("/api/comparisons", json={"rig": str(rig["id"]), "methods": ["no_aug"], "labeled": [1],
                                                       "label_pool": ["cam00"],
                                                       "base_spec": {"preset": "tiny", "iterations": 10}})
    assert reply.status_code == 201, reply.text
    run = reply.json()["runs"][0]["id"]
    worker = service.api.post("/api/worker/register", json={"name": "w"}).json()["id"]
    claim = None
    while claim is None or claim["run"] != run:  # the first test's relaunched run is queued before it
        claim = service.api.post("/api/worker/claim", json={"worker": worker}).json()
    reply = service.api.post(f"/api/worker/runs/{run}/result",
                             json={"worker": worker, "attempt": claim["attempt"], "state": "failed", "error": "boom"})
    assert reply.status_code == 200, reply.text
    page.goto(f"{service.url}/#/runs/{run}")
    page.wait_for_selector("#label-next[data-loaded]", timeout=60_000)
    assert page.locator("#label-next-none").inner_text() == (f"run {run} is failed: suggestions come from a "
                                                             "succeeded run's final model")
