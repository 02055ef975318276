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


def finished_with_predictions(api, folder) -> tuple[int, dict]:
    """A run finished through the worker API with a predictions zip of the rig's own masks."""
    import io
    import zipfile

    import subprocess

    from tests.web.conftest import crossview

    subprocess.run(crossview("synth", "--rig", "ring", "--cameras", "2", "--frames", "1", "--size", "32x24",
                             "--out", str(folder)), check=True, capture_output=True)
    rig = api.post("/api/rigs", json={"name": "exports"}).json()  # its own name: the module shares one server
    base = f"/api/rigs/{rig['id']}"
    assert api.post(f"{base}/calibration", files=[("files", ("rig.json", (folder / "rig.json").read_bytes()))]
                    ).status_code == 200
    for kind, route in (("images", "frames"), ("masks", "masks")):
        paths = sorted((folder / kind).glob("*/*.png"))
        response = api.post(f"{base}/{route}", files=[("files", (p.name, p.read_bytes())) for p in paths],
                            data={"camera": [p.parent.name for p in paths], "frame": [str(int(p.stem)) for p in paths]})
        assert response.status_code == 200, response.text
    response = api.post("/api/comparisons", json={
        "rig": str(rig["id"]), "name": "exports", "methods": ["no_aug"], "labeled": [1],
        "base_spec": {"preset": "tiny", "iterations": 10, "input_size": 32}})
    assert response.status_code == 201, response.text[:1000]
    mine = response.json()["runs"][0]["id"]
    worker = api.post("/api/worker/register", json={"name": "exports"}).json()["id"]
    claim = {"run": None}
    while claim["run"] != mine:  # the oldest queued run first: other tests' runs of this server before ours
        reply = api.post("/api/worker/claim", json={"worker": worker})
        assert reply.status_code == 200, (reply.status_code, reply.text[:300])
        claim = reply.json()
    lease = {"worker": worker, "attempt": claim["attempt"]}
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for path in sorted((folder / "masks").rglob("*.png")):
            archive.writestr(f"masks/{path.parent.name}/{path.name}", path.read_bytes())
        archive.writestr("predictions.json", "{}")
    stored = api.put(f"/api/worker/runs/{claim['run']}/predictions", content=buffer.getvalue(), params=lease,
                     headers={"content-type": "application/zip"})
    assert stored.status_code == 200, stored.text
    done = api.post(f"/api/worker/runs/{claim['run']}/result", json={
        **lease, "state": "succeeded", "result": {"metrics": {"iou": 0.5}, "predictions_sha256": stored.json()["sha256"]}})
    assert done.status_code == 200, done.text
    return claim["run"], rig


def test_run_page_offers_the_predictions_for_each_labeling_tool(service, page, tmp_path):
    from crossview.masks.cvat import read_cvat

    run, _ = finished_with_predictions(service.api, tmp_path / "rig")
    page.goto(f"{service.url}/#/runs/{run}")
    page.wait_for_selector("main[data-loaded]", timeout=60_000)
    for fmt in ("cvat", "labelstudio", "coco-rle", "coco-polygons"):
        href = page.locator(f"#export-{fmt}").get_attribute("href")
        assert href == (f"/api/runs/{run}/predictions?format={fmt}&category=subject"
                        f"&name_pattern=%7Bcamera%7D%2F%7Bframe%7D.png"), href
    page.fill("#export-category", "monkey")
    page.fill("#export-pattern", "{camera}/frame_{frame}.PNG")
    with page.expect_download() as info:
        page.click("#export-cvat")
    download = info.value
    assert download.suggested_filename == f"run-{run}-predictions-cvat.xml"
    images = read_cvat(open(download.path(), "rb").read(), "cvat.xml", max_pixels=1 << 20, max_parse_bytes=1 << 22)
    assert [i.source for i in images] == ["cam00/frame_000000.PNG", "cam01/frame_000000.PNG"]
    assert all(s.category == "monkey" for i in images for s in i.shapes) and any(i.annotated for i in images)
    shot(page, "run-page-labeling-tool-downloads")
