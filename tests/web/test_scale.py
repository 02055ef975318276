"""200 runs in one comparison: the runs table and the charts render in the browser; the time is
measured and printed (issue "Browser UI": under one second is the goal; a test never asserts a
timing). The runs' metrics and results are posted through the worker API, as a worker would."""
from __future__ import annotations

import itertools
import re
import subprocess
import time
from pathlib import Path

import pytest

from tests.web.conftest import crossview, shot

RUNS = 200
ITERATIONS = 100
METHODS = ["no_aug", "prior", "cross"]



# The comparison page's User Timing measures of its last update: fetch, render, page (from
# entering the page) in ms, and at_ms from the document's navigation start to all of it drawn.
RENDER_TIMES = """() => {
  const last = (name) => performance.getEntriesByName(name).at(-1);
  const page = last('crossview:page');
  return { runs: page.detail.runs, fetch_ms: last('crossview:fetch').duration,
           render_ms: last('crossview:render').duration, page_ms: page.duration,
           at_ms: page.startTime + page.duration };
}"""


def upload_rig(api, folder: Path) -> dict:
    rig = api.post("/api/rigs", json={"name": "scale"}).json()
    base = f"/api/rigs/{rig['id']}"
    assert api.post(f"{base}/calibration", files=[("files", ("rig.json", (folder / "rig.json").read_bytes()))]).status_code == 200
    for kind, route in (("images", "frames"), ("masks", "masks")):
        paths = sorted((folder / kind).glob("*/*.png"))
        response = api.post(f"{base}/{route}", files=[("files", (p.name, p.read_bytes())) for p in paths],
                            data={"camera": [p.parent.name for p in paths], "frame": [str(int(p.stem)) for p in paths]})
        assert response.status_code == 200, response.text
    return rig


def synth_and_upload(api, folder: Path, rig: str, cameras: int, frames: int, size: str) -> dict:
    """A synthetic rig written by `crossview synth` into ``folder`` and uploaded; the rig's row."""
    subprocess.run(crossview("synth", "--rig", rig, "--cameras", str(cameras), "--frames", str(frames),
                             "--size", size, "--out", str(folder)), check=True, capture_output=True)
    return upload_rig(api, folder)


def fill_runs(api, comparison: dict) -> None:
    """Claim every run as one worker; post a loss curve and an IoU per run; finish all but 10."""
    worker = api.post("/api/worker/register", json={"name": "scale-test"}).json()["id"]
    for i in range(RUNS):
        response = api.post("/api/worker/claim", json={"worker": worker})
        assert response.status_code == 200, (i, response.status_code, response.text[:300])
        claim = response.json()
        lease = {"worker": worker, "attempt": claim["attempt"]}
        points = [{"name": "loss/total", "iteration": it, "value": 1.0 / (1 + 0.02 * it + 0.001 * i)}
                  for it in range(1, ITERATIONS + 1)]
        points += [{"name": "metric/iou", "iteration": it, "value": 0.3 + 0.004 * it + 0.0005 * i}
                   for it in (25, 50, 75, 100)]
        assert api.post(f"/api/worker/runs/{claim['run']}/metrics", json={**lease, "points": points}).status_code == 200
        if i < RUNS - 10:
            result = {"metrics": {"iou": 0.5 + 0.001 * i, "pixel_acc": 0.9 + 0.0002 * i}}
            response = api.post(f"/api/worker/runs/{claim['run']}/result",
                                json={**lease, "state": "succeeded", "result": result})
            assert response.status_code == 200, response.text


def test_200_runs_table_and_charts_render(service, page, tmp_path):
    folder = tmp_path / "rig"
    # Table 1 has one cell per method and labeled count: 200 cells need 67 counts, so 70 cameras.
    rig = synth_and_upload(service.api, folder, "dome", cameras=70, frames=1, size="32x24")
    cameras = [c["name"] for c in service.api.get(f"/api/rigs/{rig['id']}/cameras").json()]
    grid = itertools.product(range(1, 68), METHODS)
    cells = [{"method": m, "labeled_cameras": cameras[:k]} for k, m in itertools.islice(grid, RUNS)]
    response = service.api.post("/api/comparisons", json={
        "rig": str(rig["id"]), "name": "two hundred", "cells": cells,
        "base_spec": {"preset": "tiny", "iterations": ITERATIONS, "input_size": 64}})
    assert response.status_code == 201, response.text[:1000]
    comparison = response.json()
    fill_runs(service.api, comparison)

    started = time.perf_counter()
    page.goto(f"{service.url}/#/comparisons/{comparison['id']}")
    page.wait_for_selector("main[data-loaded]", timeout=120_000)
    wall = time.perf_counter() - started
    assert page.locator("#runs-table tbody tr").count() == RUNS
    assert page.locator("#curves svg:first-child g.series").count() == RUNS
    assert page.locator("#runs-table tr[data-state=succeeded]").count() == RUNS - 10
    # The listing's last loss and worker reach the table (no request per run gives them now).
    first = page.locator("#runs-table tbody tr").first
    assert first.locator("td").nth(7).inner_text() == f"{1.0 / (1 + 0.02 * ITERATIONS):.3f}"
    assert first.locator("td").nth(9).inner_text() == "scale-test"
    measured = page.evaluate(RENDER_TIMES)
    # The poll after the first: every finished run's curve is cached, as while a user watches.
    page.evaluate("performance.clearMeasures()")
    page.wait_for_function("() => performance.getEntriesByName('crossview:page').length", timeout=60_000)
    again = page.evaluate(RENDER_TIMES)
    api_calls = page.evaluate("""() => performance.getEntriesByType('resource').filter((e) => e.name.includes('/api/'))
      .map((e) => [e.name.replace(location.origin, ''), Math.round(e.startTime), Math.round(e.duration)])""")
    print(f"\n200-run comparison in the browser: first load {wall:.2f} s wall in the test "
          f"({measured['at_ms']:.0f} ms from the document's navigation start to table, Table 1 and charts drawn; "
          f"{measured['page_ms']:.0f} ms of it in the page: fetch {measured['fetch_ms']:.0f} ms, "
          f"render {measured['render_ms']:.0f} ms); next poll fetch {again['fetch_ms']:.0f} ms, "
          f"render {again['render_ms']:.0f} ms")
    print("API requests of the first load (path, start ms, duration ms):",
          *[f"  {path[:90]} {start} {took}" for path, start, took in api_calls[:8]], sep="\n")
    # One request for the listing, one for every run's curves: no request per run any more (the
    # run states, /api/runs/states, are read once per page load).
    assert not [path for path, _, _ in api_calls if re.match(r"/api/runs/\d", path)], api_calls
    shot(page, "08-comparison-200-runs")

    # Cancel a running run and retry it, by keyboard; the table follows without a reload.
    row = page.locator("#runs-table tr[data-state=running]").first
    run_id = row.get_attribute("data-run")
    page.focus(f"button[aria-label='Cancel run {run_id}']")
    page.keyboard.press("Enter")
    page.wait_for_selector(f"#runs-table tr[data-run='{run_id}'][data-state=cancelled]")
    assert service.api.get(f"/api/runs/{run_id}").json()["state"] == "cancelled"
    page.focus(f"button[aria-label='Retry run {run_id}']")
    page.keyboard.press("Enter")
    page.wait_for_selector(f"#runs-table tr[data-run='{run_id}'][data-state=queued]")
    assert service.api.get(f"/api/runs/{run_id}").json()["state"] == "queued"
