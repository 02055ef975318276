"""``crossview serve --live`` in the browser: while a run runs, its page offers the live stream
(``run.live_url``), and the bundled web viewer opened from that link connects to rerun's gRPC
proxy (another origin: the proxy must answer CORS) and shows the run's recording as the worker
streams it. Real server, proxy, worker and Chromium; the viewer's own state is read back."""
from __future__ import annotations

import time
from urllib.parse import parse_qs, urlparse

import pytest

from tests.support.servers import free_port
from tests.web.conftest import Service, page_bytes, protobuf_strings, shot
from tests.web.test_scale import synth_and_upload

VIEWER_VIEWPORT = {"width": 800, "height": 500}


@pytest.fixture(scope="module")
def service(tmp_path_factory, processes) -> Service:
    live_port = free_port()
    started = Service(tmp_path_factory.mktemp("service"), processes, serve_args=("--live", "--live-port", str(live_port)))
    started.live_url = f"rerun+http://127.0.0.1:{live_port}/proxy"
    return started


def test_a_running_run_links_its_live_stream_and_the_viewer_receives_it(service, page, tmp_path):
    folder = tmp_path / "rig"
    rig = synth_and_upload(service.api, folder, "dome", cameras=4, frames=2, size="64x48")
    # Long enough to still be running while the page and the viewer load; cancelled at the end.
    response = service.api.post("/api/comparisons", json={
        "rig": str(rig["id"]), "name": "live", "cells": [{"method": "cross", "labeled_cameras": ["cam00", "cam01"]}],
        "base_spec": {"preset": "tiny", "iterations": 20000, "input_size": 32, "log_interval": 5,
                      "eval_interval": 50, "checkpoint_interval": 1000, "record_views": 2}})
    assert response.status_code == 201, response.text[:1000]
    [run] = [r["id"] for r in service.api.get("/api/runs", params={"comparison": response.json()["id"]}).json()["runs"]]
    # Not running yet: no live link (the proxy only gets what a running worker tees).
    assert service.api.get(f"/api/runs/{run}").json()["live_url"] is None
    # No warm-up: the run's first iterations pay the imports instead, under serve's 60 s lease; the
    # worker's tiny run of its own was 50 s of this test's 150 s on a loaded machine (2026-12-21).
    service.start_worker(warm_up=False)
    deadline = time.monotonic() + 180
    while (record := service.api.get(f"/api/runs/{run}").json())["state"] != "running":
        assert record["state"] == "queued" and time.monotonic() < deadline, (record["state"], service.processes.logs())
        time.sleep(0.2)
    assert record["live_url"] == service.live_url

    page.goto(f"{service.url}/#/runs/{run}")
    page.wait_for_selector("#watch-live")
    href = page.get_attribute("#watch-live", "href")
    assert parse_qs(urlparse(href).query)["url"] == [service.live_url]
    assert page.input_value("#live-command") == f"rerun {service.live_url}"
    shot(page, "15-run-with-live-link")

    # The viewer redraws every arriving iteration, in software (no GPU), on the page's thread that
    # also takes the stream in: at the page's 1300x900 its recording was named 26-33 s after it
    # started, at 800x500 3-3.4 s, the whole test 139-169 s against 77-91 s, under four CPU hogs
    # on 2 cores (2026-12-21, docs/benchmarks.md "The live viewer's test"). CI's loaded machine
    # starved the big page for minutes.
    page.set_viewport_size(VIEWER_VIEWPORT)
    opened = time.monotonic()
    phases = {}  # seconds since the viewer's page was opened, for the failure message
    page.goto(f"{service.url}{href}")
    phases["loaded"] = round(time.monotonic() - opened, 1)
    page.wait_for_function("() => window._handle", timeout=120_000)
    phases["handle"] = round(time.monotonic() - opened, 1)
    # The viewer's own state (WebHandle.viewer_state()) names the run's recording once the stream
    # has reached it through the proxy; a viewer that cannot reach the proxy shows none. (Here the
    # page's origin is loopback, which rerun allows anyway; tests/worker/test_live.py checks that
    # the proxy allows a lab network's origin too.)
    want = f"Recording:crossview:{run}"
    # Polled every 500 ms, not every animation frame: each poll serializes the viewer's state
    # (and below, its whole recording) inside the page the viewer is drawing in.
    try:
        page.wait_for_function("(want) => new TextDecoder().decode(window._handle.viewer_state()).includes(want)",
                               arg=want, timeout=120_000, polling=500)
    except Exception as exc:
        phases[f"wait ended ({type(exc).__name__}: {str(exc)[:300]})"] = round(time.monotonic() - opened, 1)
        state = protobuf_strings(page_bytes(page, "window._handle.viewer_state()"))
        phases["state read back"] = round(time.monotonic() - opened, 1)
        raise AssertionError(f"the viewer never named {want}: phases {phases}, {len(page.console_lines)} console "
                             f"lines, its state {sorted(state)[:40]}, console "
                             f"{page.console_lines[-20:]}, processes {service.processes.logs()[-6000:]}") from None
    state = protobuf_strings(page_bytes(page, "window._handle.viewer_state()"))
    assert want in state, sorted(state)
    # Iterations keep arriving while it runs: the viewer's store grows between two reads.
    # The length is read in the page: the recording's bytes never cross to Python as a JSON array.
    first = page.evaluate("() => window._handle.save_recording().length")
    assert first > 0
    page.wait_for_function("(n) => window._handle.save_recording().length > n", arg=first, timeout=60_000,
                           polling=500)
    assert service.api.get(f"/api/runs/{run}").json()["state"] == "running"
    assert not [line for line in page.console_lines if "Rerun has crashed" in line]
    assert service.api.post(f"/api/runs/{run}/cancel").status_code == 200
    deadline = time.monotonic() + 60
    while (record := service.api.get(f"/api/runs/{run}").json())["state"] == "running":
        assert time.monotonic() < deadline
        time.sleep(0.2)
    assert record["state"] == "cancelled" and record["live_url"] is None
    # The picture of what the viewer received, taken once the stream has stopped: while the
    # worker trains and the viewer redraws every arriving iteration, a screenshot on a loaded
    # 2-core machine waited past 30 s for a frame (CI, 2026-12-19).
    shot(page, "16-viewer-live", timeout_ms=120_000)
