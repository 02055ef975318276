"""The run page keeps following its run through a failed update (a restarting server, a dropped
connection): it shows the error, tries again, and clears the error once an update works, as the
comparison page does."""
from __future__ import annotations

import re

from tests.web.conftest import shot
from tests.web.test_scale import synth_and_upload


def test_run_page_retries_after_a_failed_update(service, page, tmp_path):
    folder = tmp_path / "rig"
    rig = synth_and_upload(service.api, folder, "ring", cameras=4, frames=1, size="32x24")
    response = service.api.post("/api/comparisons", json={
        "rig": str(rig["id"]), "name": "retry", "methods": ["no_aug"], "labeled": [1],
        "base_spec": {"preset": "tiny", "iterations": 10, "input_size": 32}})
    assert response.status_code == 201, response.text[:1000]
    run = response.json()["runs"][0]["id"]  # queued: no worker here, so the page keeps polling

    page.goto(f"{service.url}/#/runs/{run}")
    page.wait_for_selector("main[data-loaded]", timeout=60_000)
    assert page.locator("main .error").count() == 0

    # Every read of the run fails for a while: the page says so ...
    run_url = re.compile(rf"/api/runs/{run}($|\?)")
    page.route(run_url, lambda route: route.abort("connectionrefused"))
    page.wait_for_selector("main .error[role=alert]", timeout=30_000)
    assert "Could not update" in page.locator("main .error").first.inner_text()
    # ... and once reads work again it is back to the run, the error gone, without a reload.
    page.unroute(run_url)
    page.wait_for_function("() => !document.querySelector('main .error')", timeout=30_000)
    shot(page, "run-page-after-a-failed-update")
