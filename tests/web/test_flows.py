"""The lab member's day in the browser (issue "Browser UI", acceptance): create a rig and upload a
synthetic rig through the page (one bad file among them), see the camera layout and the hull check,
launch a 3-method comparison of tiny runs by keyboard (an API error first, shown at its field),
watch the runs table reach succeeded without a reload, read the curves, Table 1 and its plot, and
open a run's recording in the rerun web viewer served by the same server."""
from __future__ import annotations

import json
import re
import subprocess
import time
from urllib.parse import parse_qs, urlparse

import pytest

from tests.web.conftest import (Service, crossview, open_chooser_by_key, page_bytes, protobuf_strings, shot,
                                unlabelled_controls)

pytestmark = pytest.mark.slow

CAMERAS, FRAMES = 6, 2
METHODS = ["no_aug", "prior", "cross"]


@pytest.fixture(scope="module")
def service(tmp_path_factory, processes) -> Service:
    """``crossview serve --workers 1``: the server and its real local worker process."""
    return Service(tmp_path_factory.mktemp("service"), processes, workers=1)


@pytest.fixture(scope="module")
def rig_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "dome"
    subprocess.run(crossview("synth", "--rig", "dome", "--cameras", str(CAMERAS), "--frames", str(FRAMES),
                             "--size", "96x72", "--seed", "0", "--out", str(out)), check=True, capture_output=True)
    # One bad file among the good ones: named like an image, but not one.
    (out / "images" / "cam00" / "000009.png").write_bytes(b"this is not a PNG")
    return out


def assert_labelled(page, what: str) -> None:
    missing = unlabelled_controls(page)
    assert not missing, f"{what}: controls without a label: {missing}"


def entity_paths(reader) -> set[str]:
    """The entity paths of a recording's chunks, rerun's own bookkeeping ("/__properties") left out."""
    return {chunk.entity_path for chunk in reader.stream() if not chunk.entity_path.startswith("/__")}


def test_rig_upload_check_launch_runs_results_viewer(service, page, rig_folder, tmp_path):
    page.goto(f"{service.url}/")
    page.wait_for_selector("#rig-name")
    assert_labelled(page, "rigs page")
    shot(page, "01-rigs-empty")

    # --- create the rig by keyboard ----------------------------------------------------------
    page.focus("#rig-name")
    page.keyboard.type("bad name!")
    page.keyboard.press("Enter")
    page.wait_for_selector("#rig-name-error:not(:empty)")  # the API's 422, at its field
    # The names rule's message (crossview/names.py), naming the bad name and why.
    assert "'bad name!' is not a name (it contains ' ')" in page.inner_text("#rig-name-error")
    page.fill("#rig-name", "")
    page.keyboard.type("dome")
    page.keyboard.press("Enter")
    page.wait_for_url(re.compile(r"#/rigs/\d+$"))
    rig_id = int(page.url.rsplit("/", 1)[1])
    page.wait_for_selector("#dropzone")

    # --- upload the folder ------------------------------------------------------------------------
    # The folder picker by keyboard: Tab to it (a visually hidden input before its visible label),
    # Enter opens the chooser; the folder is given to that chooser.
    open_chooser_by_key(page, "#upload-folder", "Enter").set_files(str(rig_folder))
    page.wait_for_selector(".upload-summary:has-text('done')", timeout=120_000)
    summary = page.inner_text(".upload-summary")
    files = 1 + 2 * CAMERAS * FRAMES  # rig.json, images, masks
    assert summary == f"done: {files} uploaded, 1 failed", (summary, page.locator("tr.failed").all_inner_texts(),
                                                             service.processes.logs())
    bad = page.locator("tr.failed")
    assert bad.count() == 1
    assert "000009.png" in bad.inner_text() and bad.locator(".status").inner_text().strip()
    assert page.locator("tr.ok").count() == files
    rig = service.api.get(f"/api/rigs/{rig_id}").json()
    assert (rig["cameras"], rig["images"], rig["masks"]) == (CAMERAS, CAMERAS * FRAMES, CAMERAS * FRAMES)

    # --- the camera layout, the frames grid and the check ---------------------------------------
    page.wait_for_selector("svg.layout .camera")
    assert page.locator("svg.layout .camera").count() == CAMERAS
    assert page.locator("svg.layout polygon.roi").count() == 1
    assert page.locator("table.frames td.view").count() == CAMERAS * FRAMES
    assert page.locator("table.frames td.masked").count() == CAMERAS * FRAMES
    page.wait_for_selector("#check-table tbody tr", timeout=120_000)
    assert page.locator("#check-table tbody tr").count() == CAMERAS
    assert page.inner_text("#worst-view").startswith("Worst view: cam")
    page.wait_for_function("() => { const i = document.querySelector('img.hull'); return i && i.complete && i.naturalWidth > 0; }")
    page.select_option("#hull-camera", "cam03")
    page.wait_for_function("() => document.querySelector('img.hull').src.includes('target=cam03') && document.querySelector('img.hull').naturalWidth > 0")
    page.wait_for_function("() => [...document.querySelectorAll('table.frames img')].every((i) => i.complete && i.naturalWidth > 0)")
    assert_labelled(page, "rig page")
    shot(page, "02-rig-uploaded-and-checked")

    # --- launch: an API error at its field, then the comparison, all by keyboard -----------------
    page.focus("a[href^='#/compare/new']")
    page.keyboard.press("Enter")
    page.wait_for_selector("form.launch")
    assert page.locator("fieldset.methods input:checked").count() == 3  # no_aug, prior, cross preselected
    for field, value in [("#lambda_s", "-1"), ("#labeled", "2"), ("#preset", None), ("#input_size", "64"),
                         ("#iterations", "10")]:
        if value is None:
            page.focus(field)
            page.select_option(field, "tiny")
            continue
        page.focus(field)
        page.keyboard.press("Control+A")
        page.keyboard.type(value)
    page.keyboard.press("Enter")
    page.wait_for_selector("#lambda_s-error:not(:empty)")
    assert "lambda_s" in page.inner_text("#lambda_s-error")
    assert page.get_attribute("#lambda_s", "aria-invalid") == "true"
    assert_labelled(page, "launch page")
    shot(page, "03-launch-with-field-error")
    page.focus("#lambda_s")
    page.keyboard.press("Control+A")
    page.keyboard.type("0.3")
    page.keyboard.press("Enter")
    page.wait_for_url(re.compile(r"#/comparisons/\d+$"))
    comparison_id = int(page.url.rsplit("/", 1)[1])

    # --- the runs table reaches succeeded without a reload ---------------------------------------
    page.evaluate("window.__sameDocument = 'yes'")
    page.wait_for_selector("#runs-table tbody tr")
    assert page.locator("#runs-table tbody tr").count() == 3
    page.wait_for_function("() => [...document.querySelectorAll('#runs-table tbody tr')].some((r) => r.dataset.state !== 'queued')",
                           timeout=120_000)
    shot(page, "04-comparison-running")
    page.wait_for_function("() => [...document.querySelectorAll('#runs-table tbody tr')].every((r) => r.dataset.state === 'succeeded')",
                           timeout=240_000)
    assert page.evaluate("window.__sameDocument") == "yes"
    # Results fill in; then the curves and the plot show one series per method.
    page.wait_for_function("() => document.querySelectorAll('#results-table td.num').length === 6 && "
                           "![...document.querySelectorAll('#results-table td.num')].some((c) => c.textContent.startsWith('–'))")
    assert [page.locator("#results-table tbody th").nth(i).inner_text() for i in range(3)] == METHODS
    assert page.locator("#results-table td.best").count() >= 2  # one per column at least
    # The table the page drew is the API's: no number made up in the browser.
    results = service.api.get(f"/api/comparisons/{comparison_id}/results").json()
    from_api = sorted(f"{v:.3f}" for row in results["rows"] for v in row["iou"] + row["pixel_acc"])
    on_page = sorted(t.replace("(best)", "").replace("★", "").strip()
                     for t in page.locator("#results-table td.num").all_inner_texts())
    assert on_page == from_api, (on_page, json.dumps(results))
    for chart in ("#results-plot svg:nth-child(1)", "#results-plot svg:nth-child(2)"):
        assert sorted(page.locator(f"{chart} g.series").evaluate_all("gs => gs.map((g) => g.dataset.series)")) == sorted(METHODS)
    page.wait_for_function("() => document.querySelectorAll('#curves svg:first-child g.series').length === 3")
    legend = page.locator("#curves svg:first-child g.legend text").all_text_contents()
    assert sorted(legend) == sorted(METHODS)
    assert_labelled(page, "comparison page")
    shot(page, "05-comparison-succeeded")

    # --- a run page: curves, log, downloads ------------------------------------------------------
    run_id = int(page.locator("#runs-table tbody tr").first.get_attribute("data-run"))
    page.focus(f"#runs-table a[href='#/runs/{run_id}']")
    page.keyboard.press("Enter")
    page.wait_for_selector("main[data-loaded]")
    assert page.inner_text("#run-state") == "succeeded"
    assert page.locator("#run-charts svg").count() == 2
    assert page.locator("#run-charts svg:first-child g.series").count() >= 2  # loss/labeled, loss/total
    assert "run" in page.inner_text("#run-log")
    # The other runs of the comparison overlaid (dashed), picked from the keyboard.
    page.focus("#overlay-runs")
    page.keyboard.press("ArrowDown")
    page.keyboard.press("Shift+ArrowDown")
    page.wait_for_function("() => document.querySelectorAll('#run-charts svg:first-child path[stroke-dasharray]').length >= 2")
    # Every legend name stays inside its chart, the overlaid runs' long ones ("#7 metric/pixel_acc_full")
    # included: cut with an ellipsis where too long, the whole name kept (data-key, tooltip).
    page.wait_for_function("() => [...document.querySelectorAll('#run-charts g.legend text')]"
                           ".some((t) => t.dataset.key.startsWith('#') && t.dataset.key.includes('metric/'))")
    past_edge = page.evaluate("""() => [...document.querySelectorAll('#run-charts svg')].flatMap((svg) =>
        [...svg.querySelectorAll('g.legend text')]
          .filter((t) => { const b = t.getBBox(); return b.x + b.width > svg.viewBox.baseVal.width; })
          .map((t) => t.dataset.key))""")
    assert past_edge == []
    # The viewer gets the run's recording as a short-lived signed link (run.recording_url), never a token.
    href = page.get_attribute("#open-viewer", "href")
    [linked] = parse_qs(urlparse(href).query)["url"]
    rrd_url = f"{service.url}/api/runs/{run_id}/recording.rrd"
    assert urlparse(href).path == "/viewer/" and re.fullmatch(re.escape(rrd_url) + r"\?exp=\d+&sig=[\w-]{43}", linked)
    assert page.input_value("#desktop-command") == f"rerun {linked}"
    with page.expect_download() as download:
        page.click("a[download^='run-']:has-text('recording')")
    assert download.value.path().stat().st_size > 0
    assert_labelled(page, "run page")
    shot(page, "06-run")

    # --- Open in viewer: the bundled rerun web viewer fetches the .rrd from the same origin -------
    expected_size = len(service.api.get(f"/api/runs/{run_id}/recording.rrd").content)
    with page.expect_response(lambda r: "/recording.rrd" in r.url, timeout=120_000) as rrd:
        page.goto(f"{service.url}{href}")
    assert rrd.value.status in (200, 206)
    assert len(rrd.value.body()) == expected_size
    # The viewer says when the recording has been read (its own log line), and did not crash.
    page.wait_for_function("() => window._handle", timeout=120_000)  # index.html sets it once started
    # The viewer decodes on the CPU (software WebGL): on a loaded CI machine reading the recording
    # took over 90 s once (CI of 2026-12-20, the viewer still logging video resets), so the wait is
    # the same as the runs' own; a viewer that never finishes still fails here.
    deadline = time.monotonic() + 240
    while not any("has finished" in line and "recording.rrd" in line for line in page.console_lines):
        assert time.monotonic() < deadline, "the viewer never finished reading the recording:\n" + "\n".join(page.console_lines[-20:])
        page.wait_for_timeout(250)
    # What the viewer shows, through its own Viewer Control API (WebHandle.viewer_state(), a
    # GetStateResponse): the run's recording is the active one, laid out by crossview's blueprint
    # (views the automatic layout never names so), one row per recorded camera. An empty viewer,
    # or one showing another recording, answers none of these.
    recording = tmp_path / "served.rrd"
    recording.write_bytes(service.api.get(f"/api/runs/{run_id}/recording.rrd").content)
    from rerun.chunk import RrdReader

    served = RrdReader(str(recording))
    [(application_id, recording_id)] = [(r.application_id, r.recording_id) for r in served.recordings()]
    # The recorded cameras: rig/<camera>/image (crossview.recording.camera_entity).
    cameras = sorted({p.split("/")[2] for p in entity_paths(served) if re.fullmatch(r"/rig/[^/]+/image", p)})
    assert cameras, sorted(entity_paths(served))
    views = ["rig and ROI", "losses", "metrics"] + [f"{c} {k}" for c in cameras for k in ("image", "prediction")]
    page.wait_for_function("""(names) => { const text = new TextDecoder().decode(window._handle.viewer_state());
      return names.every((n) => text.includes(n)); }""", arg=views, timeout=60_000)
    state = protobuf_strings(page_bytes(page, "window._handle.viewer_state()"))
    assert f"Recording:{application_id}:{recording_id}" in state, sorted(state)
    assert set(views) <= state, sorted(state)
    assert {"2D", "3D", "TimeSeries"} <= state
    # The viewer's own store holds every entity of the served recording (WebHandle.save_recording(),
    # the active recording as the viewer has it, read back with rerun's reader).
    held = tmp_path / "viewer.rrd"
    held.write_bytes(page_bytes(page, "window._handle.save_recording()"))
    assert entity_paths(RrdReader(str(held))) == entity_paths(served)
    # On a panic the viewer's page removes its canvas and logs "Rerun has crashed".
    assert page.locator("canvas#the_canvas_id").count() == 1
    assert not [line for line in page.console_lines if "Rerun has crashed" in line]
    shot(page, "07-viewer")

    # --- the lists, now that they hold something -------------------------------------------------
    page.goto(f"{service.url}/#/rigs")
    page.wait_for_selector(f"a[href='#/rigs/{rig_id}']")
    shot(page, "09-rigs-list")
    page.goto(f"{service.url}/#/comparisons")
    page.wait_for_selector(f"a[href='#/comparisons/{comparison_id}']")
    assert "3 succeeded" in page.inner_text("main table")
    assert_labelled(page, "comparisons page")
    shot(page, "10-comparisons-list")
