"""A page of another origin in the user's browser against the tokenless loopback server
(docs/security/origins.md): real Chromium, a real ``crossview serve``, and a second tiny HTTP
server on another loopback port serving the other page. What that page sends is refused (the
server answers 403, seen on the network) and changes nothing; the crossview UI itself, on its own
origin, still cancels the same run."""
from __future__ import annotations

import subprocess
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from tests.web.conftest import crossview, shot
from tests.web.test_scale import upload_rig

PAGE = b"""<!doctype html><html><head><title>another site</title></head>
<body><h1>Another page on this machine</h1><p id="done">working</p></body></html>"""


class OtherPage(BaseHTTPRequestHandler):
    def do_GET(self):  # noqa: N802 (http.server's name)
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.send_header("Content-Length", str(len(PAGE)))
        self.end_headers()
        self.wfile.write(PAGE)

    def log_message(self, *args):
        pass


@pytest.fixture(scope="module")
def other_origin():
    server = ThreadingHTTPServer(("127.0.0.1", 0), OtherPage)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


@pytest.fixture(scope="module")
def queued(service, tmp_path_factory):
    """A rig with its calibration, frames and masks, and a comparison whose one run stays queued
    (this server has no worker)."""
    folder = tmp_path_factory.mktemp("rig") / "rig"
    subprocess.run(crossview("synth", "--rig", "dome", "--cameras", "4", "--frames", "2", "--size", "64x48",
                             "--out", str(folder)), check=True, capture_output=True)
    rig = upload_rig(service.api, folder)
    response = service.api.post("/api/comparisons", json={
        "rig": str(rig["id"]), "name": "target", "cells": [{"method": "cross", "labeled_cameras": ["cam00", "cam01"]}],
        "base_spec": {"preset": "tiny", "iterations": 50, "input_size": 32}})
    assert response.status_code == 201, response.text[:500]
    [run] = [r["id"] for r in response.json()["runs"]]
    return {"rig": rig["id"], "run": run, "folder": folder}


def test_a_page_of_another_loopback_origin_cannot_drive_the_server(service, page, other_origin, queued):
    rig, run = queued["rig"], queued["run"]
    before = service.api.get(f"/api/rigs/{rig}").json()
    seen: list[tuple[str, str, int]] = []
    page.on("response", lambda r: r.url.startswith(service.url) and seen.append((r.request.method, r.url, r.status)))
    page.goto(other_origin)
    results = page.evaluate("""async ({ server, run, rig, calibration }) => {
      const out = {};
      const attempt = async (name, url, init) => {
        try { const r = await fetch(url, init); out[name] = r.type === "opaque" ? "opaque" : r.status; }
        catch (err) { out[name] = "error: " + err.name; }
      };
      // "Simple" requests: no preflight, the browser sends them whatever the server's CORS says.
      await attempt("cancel no-cors", `${server}/api/runs/${run}/cancel`, { method: "POST", mode: "no-cors" });
      await attempt("cancel cors", `${server}/api/runs/${run}/cancel`, { method: "POST" });
      const form = new FormData();
      form.append("files", new Blob([calibration], { type: "application/json" }), "rig.json");
      await attempt("upload", `${server}/api/rigs/${rig}/calibration`, { method: "POST", mode: "no-cors", body: form });
      await attempt("create", `${server}/api/rigs`, { method: "POST", mode: "no-cors", body: '{"name": "evil"}',
                                                      headers: { "Content-Type": "text/plain" } });
      // Needs a preflight, which the server does not grant.
      await attempt("delete", `${server}/api/rigs/${rig}`, { method: "DELETE" });
      // A read by script: refused by the server (and unreadable without CORS anyway).
      await attempt("read", `${server}/api/runs/${run}`, {});
      // A subresource: an image of the rig, which would load (and could be drawn) from any page.
      out.image = await new Promise((resolve) => {
        const img = new Image();
        img.onload = () => resolve("loaded");
        img.onerror = () => resolve("refused");
        img.src = `${server}/api/rigs/${rig}/frames/0/hull?target=cam01`;
      });
      // The classic cross-site request forgery: an HTML form posted into a hidden frame.
      const sink = document.createElement("iframe");
      sink.name = "sink"; sink.hidden = true;
      document.body.append(sink);
      const csrf = document.createElement("form");
      csrf.method = "post"; csrf.action = `${server}/api/runs/${run}/cancel`; csrf.target = "sink";
      document.body.append(csrf);
      await new Promise((resolve) => { sink.onload = resolve; csrf.submit(); setTimeout(resolve, 10000); });
      // The UI in a frame of this page (clickjacking): the browser refuses to show it.
      const frame = document.createElement("iframe");
      frame.src = `${server}/`;
      frame.width = 600; frame.height = 200;
      document.body.append(frame);
      await new Promise((resolve) => { frame.onload = resolve; setTimeout(resolve, 10000); });
      document.getElementById("done").textContent = JSON.stringify(out);
      return out;
    }""", {"server": service.url, "run": run, "rig": rig,
           "calibration": (queued["folder"] / "rig.json").read_text()})
    shot(page, "17-other-origin-refused")
    [framed] = [f for f in page.frames if f != page.main_frame and f.name != "sink"]
    assert framed.url.startswith("chrome-error://"), framed.url  # blocked by frame-ancestors 'self'

    # Nothing the page sent worked: opaque or failed answers in the page, 403 on the network.
    assert results["cancel no-cors"] == "opaque" and results["cancel cors"] == "error: TypeError", results
    assert results["upload"] == "opaque" and results["create"] == "opaque", results
    assert results["delete"] == "error: TypeError" and results["read"] == "error: TypeError", results
    assert results["image"] == "refused", results
    statuses = {(method, url.split(service.url, 1)[1]): status for method, url, status in seen}
    cancels = [status for method, url, status in seen if (method, url) == ("POST", f"{service.url}/api/runs/{run}/cancel")]
    assert len(cancels) >= 2 and set(cancels) == {403}, seen  # the fetches and the form
    assert statuses[("POST", f"/api/rigs/{rig}/calibration")] == 403, seen
    assert statuses[("POST", "/api/rigs")] == 403, seen
    # (The image's 403 is JSON, which Chromium's ORB keeps from the page and from Playwright: on main
    # it answered 200 and the image loaded.)
    assert statuses.get(("GET", f"/api/rigs/{rig}/frames/0/hull?target=cam01"), 403) == 403, seen
    assert ("DELETE", f"/api/rigs/{rig}") not in statuses, seen  # the preflight failed: never sent
    # The store is as it was: the run still queued, the rig's manifest unchanged, no new rig.
    assert service.api.get(f"/api/runs/{run}").json()["state"] == "queued"
    after = service.api.get(f"/api/rigs/{rig}").json()
    assert after["manifest"] == before["manifest"]
    assert "evil" not in [r["name"] for r in service.api.get("/api/rigs").json()]

    # The crossview UI on its own origin still works: its Cancel button cancels the run.
    page.goto(f"{service.url}/#/runs/{run}")
    page.wait_for_selector("main[data-loaded]")
    page.click(f"button[aria-label='Cancel run {run}']")
    page.wait_for_function("() => document.querySelector('#run-state').textContent === 'cancelled'")
    assert service.api.get(f"/api/runs/{run}").json()["state"] == "cancelled"
    own = [s for m, url, s in seen if m == "POST" and url == f"{service.url}/api/runs/{run}/cancel"]
    assert own[-1] == 200, seen
