"""The launch form's starting weights (spec fields ``init`` and ``backbone_weights``, docs/spec.md)
against a real ``crossview serve``: "Start from" a finished run of the rig sends ``init: "run:ID"``
(the launched run's spec says so); a bad checkpoint path or a bad combination is answered by the
server's 422, shown next to the field it names, and creates no run."""
from __future__ import annotations

import json

from tests.web.conftest import shot, unlabelled_controls
from tests.server.rigdata import loaded_rig, write_synth_rig

TINY = {"preset": "tiny", "iterations": 10, "input_size": 32}


def run_count(api) -> int:
    return len(api.get("/api/runs", params={"limit": 1000}).json()["runs"])


def finished_runs(api, rig: dict, labeled: list[int]) -> list[int]:
    """One no_aug run per labeled count on ``rig``, each claimed, given a checkpoint and finished
    (succeeded) through the worker API, as a worker would."""
    reply = api.post("/api/comparisons", json={"rig": str(rig["id"]), "name": "source", "methods": ["no_aug"],
                                               "labeled": labeled, "base_spec": TINY})
    assert reply.status_code == 201, reply.text[:1000]
    wanted = {r["id"] for r in reply.json()["runs"]}
    worker = api.post("/api/worker/register", json={"name": "init-source"}).json()["id"]
    done = []
    while len(done) < len(wanted):
        claim = api.post("/api/worker/claim", json={"worker": worker})
        assert claim.status_code == 200, (claim.status_code, claim.text[:300])
        claim = claim.json()
        lease = {"worker": worker, "attempt": claim["attempt"]}
        stored = api.put(f"/api/worker/runs/{claim['run']}/checkpoint", content=b"weights",
                         params={**lease, "iteration": 10})
        assert stored.status_code == 200, stored.text
        result = api.post(f"/api/worker/runs/{claim['run']}/result",
                          json={**lease, "state": "succeeded", "result": {"metrics": {"iou": 0.5}}})
        assert result.status_code == 200, result.text
        done.append(claim["run"])
    assert set(done) == wanted
    return sorted(done)


def open_form(page, service, rig: dict) -> None:
    page.goto(f"{service.url}/#/compare/new?rig={rig['id']}")
    page.wait_for_selector("form.launch #init-run[data-loaded]", state="attached")
    page.fill("#iterations", "10")
    page.select_option("#preset", "tiny")
    page.fill("#input_size", "32")
    page.uncheck("input[name=method][value=prior]")
    page.uncheck("input[name=method][value=cross]")
    page.fill("#labeled", "1")


def submit_refused(page) -> dict:
    """Submit the form; the server's answer must be a 422. Its body."""
    with page.expect_response(lambda r: r.url.endswith("/api/comparisons") and r.request.method == "POST") as sent:
        page.click("form.launch button[type=submit]")
    assert sent.value.status == 422, sent.value.text()
    return sent.value.json()


def test_a_run_started_from_a_finished_run_of_the_rig(service, page, tmp_path):
    rig = loaded_rig(service.api, write_synth_rig(tmp_path / "rig"), name="init-source")
    older, newer = finished_runs(service.api, rig, [1, 2])
    queued = service.api.post("/api/comparisons", json={"rig": str(rig["id"]), "methods": ["no_aug"], "labeled": [1],
                                                        "base_spec": TINY}).json()["runs"][0]["id"]
    open_form(page, service, rig)
    # From scratch by default; no backbone weights for the default model (deeplab is not torchvision's).
    assert page.is_checked("#init-none")
    assert not page.is_visible("#backbone_weights")
    page.check("#init-from-run")
    # The rig's succeeded runs, newest first; a queued run is nothing to start from.
    options = page.eval_on_selector_all("#init-run option", "os => os.map((o) => o.value)")
    assert options == [str(newer), str(older)], options
    assert str(queued) not in options
    page.select_option("#init-run", str(older))
    assert not unlabelled_controls(page)
    shot(page, "launch-init-from-a-run")
    with page.expect_response(lambda r: r.url.endswith("/api/comparisons") and r.request.method == "POST") as sent:
        page.click("form.launch button[type=submit]")
    assert sent.value.status == 201, sent.value.text()
    assert json.loads(sent.value.request.post_data)["base_spec"]["init"] == f"run:{older}"
    page.wait_for_url("**/#/comparisons/*")
    launched = sent.value.json()["runs"]
    assert len(launched) == 1
    spec = service.api.get(f"/api/runs/{launched[0]['id']}").json()["spec"]
    assert spec["init"] == f"run:{older}" and spec.get("backbone_weights") is None


def test_a_bad_path_or_combination_shows_the_servers_error_at_the_field_and_creates_no_run(service, page, tmp_path):
    rig = loaded_rig(service.api, write_synth_rig(tmp_path / "rig"), name="init-refused")
    open_form(page, service, rig)
    before = run_count(service.api)
    # This rig has no finished run: nothing to pick, and the form says so.
    assert page.is_disabled("#init-from-run") and page.is_disabled("#init-run")
    assert "no finished run yet" in page.inner_text("#init")

    # A checkpoint path the spec refuses ('run:' names a run by its number): the server's words at "Start from".
    page.check("#init-from-file")
    page.fill("#init-path", "run:latest")
    body = submit_refused(page)
    assert [d["loc"] for d in body["detail"]] == [["body", "base_spec", "init"]], body
    error = page.inner_text("#init-error")
    assert "names a run by its id" in error, error
    assert page.get_attribute("#init", "aria-invalid") == "true"
    assert page.evaluate("document.activeElement.id") == "init-path"  # the refused input has the focus
    assert page.inner_text("#backbone_weights-error") == ""
    assert run_count(service.api) == before

    # A torchvision model: its backbone weights field appears (and the preset, deeplab's, is off).
    page.select_option("#model", "deeplabv3_resnet18")
    assert page.is_visible("#backbone_weights")
    assert page.is_disabled("#preset")
    assert not unlabelled_controls(page)
    # Backbone weights and a checkpoint together: init replaces every weight, so the server refuses.
    page.fill("#init-path", "/data/ckpt/monkey-a.pt")
    page.fill("#backbone_weights", "/data/weights/resnet18-f37072fd.pth")
    shot(page, "launch-init-before-a-refused-combination")
    body = submit_refused(page)
    sent = body["detail"]
    assert [d["loc"] for d in sent] == [["body", "base_spec", "backbone_weights"]], body
    error = page.inner_text("#backbone_weights-error")
    assert "give one: init replaces every weight" in error, error
    assert page.get_attribute("#backbone_weights", "aria-invalid") == "true"
    assert page.inner_text("#init-error") == ""  # the last answer's errors only
    assert page.inner_text("#form-error") == ""
    shot(page, "launch-init-refused-combination")
    assert run_count(service.api) == before

    # Back to deeplab: the backbone field hides and is not sent.
    page.select_option("#model", "deeplab")
    assert not page.is_visible("#backbone_weights")
    page.check("#init-none")
    with page.expect_request(lambda r: r.url.endswith("/api/comparisons") and r.method == "POST") as request:
        page.click("form.launch button[type=submit]")
    spec = json.loads(request.value.post_data)["base_spec"]
    assert "init" not in spec and "backbone_weights" not in spec and spec["model"] == "deeplab", spec
    page.wait_for_url("**/#/comparisons/*")
    assert run_count(service.api) == before + 1
