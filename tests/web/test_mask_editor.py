"""The mask editor (issue 23, item 3) in the browser against a real ``crossview serve``: a
polygon (vertices clicked, one dragged, one deleted), a brush stroke and an eraser stroke over a
run's prediction of the view, undo and redo by keyboard, saved through the mask API; the stored
mask read back through the API holds exactly the pixels computed here from the coordinates the
test drove (raster.js's rules, written again below in numpy), in a new manifest version, and the
run launched before keeps its own. Then a 1920x1080 frame zoomed by the wheel and panned with
Space+drag and the middle button: what is drawn lands at the image coordinates this test computes
from the view's formula (web/static/js/editor/editor.js), not from the page's own numbers."""
from __future__ import annotations

import io
import json
import math
import zipfile

import numpy as np
import pytest

from tests.web.conftest import shot, unlabelled_controls

cv2 = pytest.importorskip("cv2")

W, H = 320, 240
PREDICTED = (slice(150, 200), slice(230, 300))  # rows, columns of the run's predicted mask of cam01
ZOOM_PER_DELTA = 0.002  # editor.js: scale *= exp(-deltaY * 0.002)


# --- raster.js's rules, independently in numpy ------------------------------------------------
def polygon_pixels(points, w, h) -> np.ndarray:
    """PNPOLY per pixel center: inside when an odd number of edges cross its row at an x beyond it."""
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    inside = np.zeros((h, w), bool)
    n = len(points)
    for i in range(n):
        (xi, yi), (xj, yj) = points[i], points[i - 1]
        if yi == yj:
            continue
        crosses = (yi > ys) != (yj > ys)
        xc = (xj - xi) * (ys - yi) / (yj - yi) + xi
        inside ^= crosses & (xs < xc)
    return inside


def capsule_pixels(a, b, r, w, h) -> np.ndarray:
    """Pixel centers within r of the segment a-b."""
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    dx, dy = b[0] - a[0], b[1] - a[1]
    px, py = xs - a[0], ys - a[1]
    length2 = dx * dx + dy * dy
    t = np.clip((px * dx + py * dy) / length2, 0, 1) if length2 else np.zeros_like(xs)
    return (px - t * dx) ** 2 + (py - t * dy) ** 2 <= r * r


# --- driving the page -----------------------------------------------------------------------
def view_of(page) -> dict:
    """The canvas's box on the page and the editor's view (scale, offset) as the page reports it."""
    return page.evaluate("""() => { const c = document.getElementById('editor-canvas'), r = c.getBoundingClientRect();
      return { left: r.left, top: r.top, width: c.width, height: c.height, scale: Number(c.dataset.scale),
               ox: Number(c.dataset.ox), oy: Number(c.dataset.oy), radius: Number(c.dataset.radius) }; }""")


def screen(view: dict, u: float, v: float) -> tuple[int, int]:
    """Image point (pixel centers at integers) -> page point: s = offset + scale * (u + 0.5), to the
    nearest whole page pixel (Chromium hands mouse events whole pixels: the rounding is done here,
    so it is at most half a page pixel, under half an image pixel at the scales used)."""
    return (round(view["left"] + view["ox"] + view["scale"] * (u + 0.5)),
            round(view["top"] + view["oy"] + view["scale"] * (v + 0.5)))


def click(page, view, u, v, button="left"):
    page.mouse.click(*screen(view, u, v), button=button)


def stroke(page, view, a, b, steps=12, button="left"):
    page.mouse.move(*screen(view, *a))
    page.mouse.down(button=button)
    page.mouse.move(*screen(view, *b), steps=steps)
    page.mouse.up(button=button)


def wait_state(page, **expected):
    """Wait until the canvas's data-* attributes say what is expected (state, not sleeps)."""
    try:
        page.wait_for_function("""(e) => { const d = document.getElementById('editor-canvas').dataset;
          return Object.entries(e).every(([k, v]) => d[k] === String(v)); }""", arg=expected, timeout=15_000)
    except Exception as exc:
        state = page.evaluate("() => ({ ...document.getElementById('editor-canvas').dataset })")
        raise AssertionError(f"expected {expected}, the editor says {state}; console {page.console_lines[-8:]} focus {page.evaluate('() => document.activeElement.outerHTML.slice(0, 200)')}") from exc


def stored_mask(api, rig: int, camera: str, frame: int) -> tuple[np.ndarray, dict]:
    entry = next(m for m in api.get(f"/api/rigs/{rig}/masks").json() if (m["camera"], m["frame"]) == (camera, frame))
    data = api.get(entry["url"]).content
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) > 0, entry


def drawn_image(w: int, h: int) -> np.ndarray:
    """drawn_rig's image as cv2 writes it (BGR: blue and green gradients, red 60-px checks)."""
    ys, xs = np.mgrid[0:h, 0:w]
    return np.stack([xs * 255 // (w - 1), ys * 255 // (h - 1), ((xs // 60 + ys // 60) % 2) * 160 + 40], -1).astype(np.uint8)


def drawn_rig(api, name: str, w: int, h: int, masks: bool = False, classes: list[str] | None = None) -> int:
    """A two-camera rig of w x h views, through the API: a written calibration (no synthetic scene:
    the editor needs an image, not a subject), a drawn image (gradients and 60-px checks) per
    camera, and optionally a mask (a disc) of each; with ``classes`` a rig of those classes, its
    masks class maps (the disc class 1)."""
    cameras = [{"name": f"cam0{i}", "width": w, "height": h, "K": [[w, 0, (w - 1) / 2], [0, w, (h - 1) / 2], [0, 0, 1]],
                "dist": [], "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [0.2 * i, 0, 3]} for i in range(2)]
    rig_json = json.dumps({"name": name, "roi": {"min": [-0.5, -0.5, -0.5], "max": [0.5, 0.5, 0.5]}, "cameras": cameras})
    created = api.post("/api/rigs", json={"name": name, **({"classes": classes} if classes else {})}).json()
    base = f"/api/rigs/{created['id']}"
    assert api.post(f"{base}/calibration", files=[("files", ("rig.json", rig_json.encode()))]).status_code == 200
    ys, xs = np.mgrid[0:h, 0:w]
    png = cv2.imencode(".png", drawn_image(w, h))[1].tobytes()
    reply = api.post(f"{base}/frames", files=[("files", ("a.png", png)), ("files", ("b.png", png))],
                     data={"camera": ["cam00", "cam01"], "frame": ["0", "0"]})
    assert reply.status_code == 200, reply.text
    if masks:
        disc = cv2.imencode(".png", (((xs - w / 2) ** 2 + (ys - h / 2) ** 2) < (h / 4) ** 2).astype(np.uint8) * (1 if classes else 255))[1]
        reply = api.post(f"{base}/masks", files=[("files", ("m0.png", disc.tobytes())), ("files", ("m1.png", disc.tobytes()))],
                         data={"camera": ["cam00", "cam01"], "frame": ["0", "0"]})
        assert reply.status_code == 200, reply.text
    return created["id"]


def run_with_prediction(api, rig: int, predicted: np.ndarray | None = None, name: str = "before-edit") -> dict:
    """A comparison's run, finished through the worker API as a worker would (claim, predictions
    zip, result), its predicted mask of cam01 frame 0 the rectangle PREDICTED (or ``predicted``)."""
    comparison = api.post("/api/comparisons", json={"rig": str(rig), "name": name, "base_spec": {
        "preset": "tiny", "iterations": 5}, "cells": [{"method": "no_aug", "labeled_cameras": ["cam00"]}]})
    assert comparison.status_code == 201, comparison.text[:500]
    worker = api.post("/api/worker/register", json={"name": "editor-test"}).json()["id"]
    claim = api.post("/api/worker/claim", json={"worker": worker}).json()
    lease = {"worker": worker, "attempt": claim["attempt"]}
    if predicted is None:
        predicted = np.zeros((H, W), np.uint8)
        predicted[PREDICTED] = 255
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("masks/cam01/000000.png", cv2.imencode(".png", predicted)[1].tobytes())
        archive.writestr("predictions.json", json.dumps({"images": [], "annotations": []}))
    stored = api.put(f"/api/worker/runs/{claim['run']}/predictions", content=buffer.getvalue(), params=lease)
    assert stored.status_code == 200, stored.text
    done = api.post(f"/api/worker/runs/{claim['run']}/result", json={
        **lease, "state": "succeeded", "result": {"metrics": {}, "predictions_sha256": stored.json()["sha256"]}})
    assert done.status_code == 200, done.text
    return api.get(f"/api/runs/{claim['run']}").json()


def test_polygon_brush_eraser_undo_redo_save_from_a_prediction(service, page, tmp_path):
    page.on("pageerror", lambda exc: page.console_lines.append(f"pageerror: {exc}"))
    rig = drawn_rig(service.api, "small", W, H, masks=True)
    run = run_with_prediction(service.api, rig)
    before = service.api.get(f"/api/rigs/{rig}/manifest").json()
    old_mask, old_entry = stored_mask(service.api, rig, "cam01", 0)

    # From the run page's link: the editor on the first view the run did not train on (cam01),
    # starting from the run's prediction of it.
    page.goto(f"{service.url}/#/runs/{run['id']}")
    page.click("#fix-from-prediction")
    # The link's #/rigs/R/edit?run=N is replaced by the view it opens at once: wait for that (a
    # wait for the short-lived first URL can miss it on a loaded machine).
    page.wait_for_url(f"**/#/rigs/{rig}/edit/cam01/0?run={run['id']}")
    page.wait_for_function("() => document.getElementById('editor-canvas')?.dataset.source === 'run:%d'" % run["id"])
    assert page.inner_text("main h1") == "Mask of cam01, frame 0"
    assert page.url.endswith(f"#/rigs/{rig}/edit/cam01/0?run={run['id']}")  # the view named, for a reload
    assert not unlabelled_controls(page), unlabelled_controls(page)
    view = view_of(page)
    assert view["scale"] > 2  # 320x240 fitted to the canvas: a screen pixel is well under an image pixel

    # --- polygon: four vertices, a fifth deleted (right-click), one dragged, Enter closes ------------
    page.keyboard.press("p")
    for u, v in [(30, 30), (140, 40), (120, 160), (25, 120), (70, 200)]:
        click(page, view, u, v)
    wait_state(page, vertices=json.dumps([[30, 30], [140, 40], [120, 160], [25, 120], [70, 200]], separators=(",", ":")))
    click(page, view, 70, 200, button="right")
    stroke(page, view, (120, 160), (130, 170), steps=5)  # drag the third vertex
    polygon = [(30, 30), (140, 40), (130, 170), (25, 120)]
    wait_state(page, vertices=json.dumps([list(p) for p in polygon], separators=(",", ":")))
    page.keyboard.press("Enter")
    wait_state(page, vertices="[]", undo=1)

    # --- brush (radius 8 -> 5 by "[") and eraser (radius 5 -> 3) --------------------------------
    page.keyboard.press("b")
    for _ in range(3):
        page.keyboard.press("[")
    wait_state(page, tool="brush", radius=5)
    brush = ((160, 60), (290, 60), 5)
    stroke(page, view, brush[0], brush[1])
    wait_state(page, undo=2)
    page.keyboard.press("e")
    page.keyboard.press("[")
    page.keyboard.press("[")
    wait_state(page, tool="eraser", radius=3)
    eraser = ((80, 10), (80, 230), 3)  # through the polygon
    stroke(page, view, eraser[0], eraser[1], steps=20)
    wait_state(page, undo=3)
    page.keyboard.press("b")
    click(page, view, 10, 220)  # a blob to be undone
    wait_state(page, undo=4)

    # --- undo and redo by keyboard: the blob and the eraser gone, the eraser back --------------------
    page.keyboard.press("Control+z")
    page.keyboard.press("Control+z")
    wait_state(page, undo=2, redo=2)
    page.keyboard.press("Control+Shift+z")
    wait_state(page, undo=3, redo=1)
    page.keyboard.press("Control+z")
    page.keyboard.press("Control+y")
    wait_state(page, undo=3, redo=1, dirty="true")
    shot(page, "editor-before-save")
    # A link away while unsaved asks first; dismissed, the page and its edits stay.
    page.once("dialog", lambda dialog: dialog.dismiss())
    page.click("nav a[href='#/rigs']")
    wait_state(page, undo=3, redo=1, dirty="true")
    assert page.url.endswith(f"/edit/cam01/0?run={run['id']}")

    # --- save (S): a new manifest version holding exactly these pixels ------------------------------
    page.keyboard.press("s")
    page.wait_for_selector("#editor-saved")
    version = int(page.get_attribute("#editor-saved", "data-version"))
    wait_state(page, dirty="false")
    assert version == before["version"] + 1
    expected = np.zeros((H, W), bool)
    expected[PREDICTED] = True
    expected |= polygon_pixels(polygon, W, H)
    expected |= capsule_pixels(*brush, W, H)
    expected &= ~capsule_pixels(*eraser, W, H)
    mask, entry = stored_mask(service.api, rig, "cam01", 0)
    assert mask.shape == (H, W)
    wrong = np.argwhere(mask != expected)
    assert not len(wrong), f"{len(wrong)} pixels differ, e.g. (row, col) {wrong[:5].tolist()}"
    assert entry["pixels"] == int(expected.sum())
    # Spot checks that are not the formulas: inside the polygon, on the stroke, erased, the blob undone.
    assert mask[100, 60] and mask[60, 225] and mask[175, 265] and not mask[100, 80] and not mask[220, 10]

    # --- the run launched before keeps its manifest, the old mask in it ----------------------------
    current = service.api.get(f"/api/rigs/{rig}/manifest").json()
    assert current["version"] == version and current["hash"] != before["hash"]
    kept = service.api.get(f"/api/runs/{run['id']}").json()
    assert kept["manifest_hash"] == run["manifest_hash"] == before["hash"]
    old = service.api.get(f"/api/manifests/{before['hash']}").json()
    assert old["version"] == before["version"]
    assert next(m["sha256"] for m in old["masks"] if (m["camera"], m["frame"]) == ("cam01", 0)) == old_entry["sha256"]
    assert old_entry["sha256"] != entry["sha256"] and not np.array_equal(old_mask, mask)

    # --- opened again from the rig page: it starts from the saved mask --------------------------------
    page.goto(f"{service.url}/#/rigs/{rig}")
    page.wait_for_selector("table.frames td[data-camera=cam00] a.edit-mask")
    assert page.get_attribute("table.frames td[data-camera=cam01] a.edit-mask", "aria-label") == "fix the cam01 mask of frame 0"
    page.wait_for_function("() => [...document.querySelectorAll('table.frames img')].every((i) => i.complete && i.naturalWidth > 0)")
    shot(page, "editor-links-on-the-rig-page")
    page.click("table.frames td[data-camera=cam00] a.edit-mask")
    page.wait_for_url(f"**/#/rigs/{rig}/edit/cam00/0")
    page.wait_for_selector("main[data-loaded]")
    page.select_option("#editor-camera", "cam01")  # the view selector moves to the other camera
    page.wait_for_url(f"**/#/rigs/{rig}/edit/cam01/0")
    page.wait_for_function("() => document.getElementById('editor-canvas')?.dataset.source === 'current'")
    page.wait_for_selector("main[data-loaded]")
    wait_state(page, pixels=int(expected.sum()), undo=0, dirty="false")
    page.click("#editor-help-button")
    assert page.locator("#editor-help kbd").count() >= 15
    page.keyboard.press("Escape")
    page.wait_for_function("() => !document.getElementById('editor-help').open")
    shot(page, "editor-corrected-mask")


def test_zoom_and_pan_on_a_1920x1080_frame_draw_at_the_right_pixels(service, page, tmp_path):
    rig = drawn_rig(service.api, "fullhd", 1920, 1080)
    version = service.api.get(f"/api/rigs/{rig}/manifest").json()["version"]
    page.goto(f"{service.url}/#/rigs/{rig}/edit/cam00/0")
    page.wait_for_function("() => document.getElementById('editor-canvas')?.dataset.source === 'empty'")
    page.wait_for_selector("main[data-loaded]")
    first = view_of(page)
    # The fitted view, computed here: the whole frame in the canvas, centered.
    cw, ch = first["width"], first["height"]
    scale = min(cw / 1920, ch / 1080)
    ox, oy = (cw - 1920 * scale) / 2, (ch - 1080 * scale) / 2
    assert (first["scale"], first["ox"], first["oy"]) == pytest.approx((scale, ox, oy))

    # Four wheel notches in, at a page point: the image point under it stays there.
    at = (round(first["left"] + 0.7 * cw), round(first["top"] + 0.6 * ch))
    page.mouse.move(*at)
    for _ in range(4):
        page.mouse.wheel(0, -100)
        factor = math.exp(100 * ZOOM_PER_DELTA)
        sx, sy = at[0] - first["left"], at[1] - first["top"]
        ox, oy, scale = sx - (sx - ox) * factor, sy - (sy - oy) * factor, scale * factor
    page.wait_for_function("(s) => Math.abs(Number(document.getElementById('editor-canvas').dataset.scale) - s) < 1e-9", arg=scale)
    # Pan: Space+drag by (-250, -120), then the middle button by (+60, +45).
    page.keyboard.down(" ")
    page.mouse.move(*at)
    page.mouse.down()
    page.mouse.move(at[0] - 250, at[1] - 120, steps=6)
    page.mouse.up()
    page.keyboard.up(" ")
    page.mouse.down(button="middle")
    page.mouse.move(at[0] - 190, at[1] - 75, steps=6)
    page.mouse.up(button="middle")
    ox, oy = ox - 250 + 60, oy - 120 + 45
    now = view_of(page)
    assert (now["scale"], now["ox"], now["oy"]) == pytest.approx((scale, ox, oy)), (now, scale, ox, oy)
    assert scale > 1.2  # zoomed in: a screen pixel is under an image pixel

    # Draw with the view computed here: image point -> page point.
    mine = {**first, "scale": scale, "ox": ox, "oy": oy}
    centre = ((first["width"] / 2 - ox) / scale - 0.5, (first["height"] / 2 - oy) / scale - 0.5)
    cu, cv = round(centre[0]), round(centre[1])
    polygon = [(cu - 120, cv - 80), (cu + 40, cv - 90), (cu + 20, cv + 60), (cu - 100, cv + 40)]
    page.keyboard.press("p")
    for u, v in polygon:
        click(page, mine, u, v)
    page.keyboard.press("Enter")
    wait_state(page, undo=1, vertices="[]")
    cut = [(cu - 60, cv - 40), (cu - 10, cv - 40), (cu - 40, cv + 20)]  # cut out of it: Shift+Enter
    for u, v in cut:
        click(page, mine, u, v)
    page.keyboard.press("Shift+Enter")
    wait_state(page, undo=2, vertices="[]")
    page.keyboard.press("b")
    page.keyboard.press("]")
    page.keyboard.press("]")
    wait_state(page, radius=10)
    brush = ((cu + 60, cv - 100), (cu + 60, cv + 100), 10)
    stroke(page, mine, brush[0], brush[1], steps=25)
    wait_state(page, undo=3)
    page.keyboard.press("Control+s")
    page.wait_for_selector("#editor-saved")
    assert int(page.get_attribute("#editor-saved", "data-version")) == version + 1

    mask, _ = stored_mask(service.api, rig, "cam00", 0)
    expected = (polygon_pixels(polygon, 1920, 1080) & ~polygon_pixels(cut, 1920, 1080)) | capsule_pixels(*brush, 1920, 1080)
    assert polygon_pixels(cut, 1920, 1080).sum() > 1000 and not mask[cv - 20, cu - 40]
    wrong = np.argwhere(mask != expected)
    assert not len(wrong), f"{len(wrong)} pixels differ, e.g. (row, col) {wrong[:5].tolist()}; centre {centre}"
    assert 1000 < cu < 1920 and 300 < cv < 1080  # the drawing is away from the frame's top-left: the pan counted
    shot(page, "editor-1920x1080-zoomed")


def test_an_edit_keeps_the_view_s_ignored_pixels(service, page, tmp_path):
    """A mask uploaded alone replaces its view's ignored pixels too (docs/service.md "Ignored
    pixels"); the editor sends the view's stored ignore mask with the edited mask, so an edit of a
    mask never drops what a labeling tool marked void."""
    rig = drawn_rig(service.api, "with-void", W, H, masks=True)
    void = np.zeros((H, W), np.uint8)
    void[:8, :] = 255  # a void border along the top
    reply = service.api.post(f"/api/rigs/{rig}/masks", files=[("files", ("v.ignore.png", cv2.imencode(".png", void)[1].tobytes()))],
                             data={"camera": ["cam00"], "frame": ["0"], "kind": ["ignore"]})
    assert reply.status_code == 200, reply.text
    before_mask, before = stored_mask(service.api, rig, "cam00", 0)
    assert before["ignore_pixels"] == 8 * W
    page.goto(f"{service.url}/#/rigs/{rig}/edit/cam00/0")
    page.wait_for_function("() => document.getElementById('editor-canvas')?.dataset.source === 'current'")
    page.wait_for_selector("main[data-loaded]")
    view = view_of(page)
    page.keyboard.press("b")
    stroke(page, view, (20, 200), (60, 200), steps=8)
    wait_state(page, undo=1)
    page.keyboard.press("s")
    page.wait_for_selector("#editor-saved")
    after_mask, after = stored_mask(service.api, rig, "cam00", 0)
    assert int(page.get_attribute("#editor-saved", "data-version")) == service.api.get(
        f"/api/rigs/{rig}/manifest").json()["version"]
    assert after_mask.sum() > before_mask.sum() and after_mask[200, 40]  # the stroke was saved
    assert (after["ignore_sha256"], after["ignore_pixels"]) == (before["ignore_sha256"], 8 * W)


def canvas_rgb(page, view, points) -> list[list[int]]:
    """The editor canvas's drawn RGB at image points (the pointer moved off it first, so no cursor)."""
    page.mouse.move(5, 5)
    return page.evaluate("""([pts, view]) => new Promise((done) => requestAnimationFrame(() => requestAnimationFrame(() => {
      const c = document.getElementById('editor-canvas'), ctx = c.getContext('2d');
      done(pts.map(([u, v]) => [...ctx.getImageData(Math.floor(view.ox + view.scale * (u + 0.5)),
        Math.floor(view.oy + view.scale * (v + 0.5)), 1, 1).data.slice(0, 3)]));
    })))""", [points, view])


def test_a_rig_of_two_classes_paints_class_ids_and_saves_a_class_map(service, page, tmp_path):
    """A rig of two classes: a binary prediction starts as the picked class (the page says so);
    the brush paints class 1, a polygon class 2 over it, the eraser background, a stroke undone;
    each class drawn in the API's colour; the save stores the class map pixel for pixel as a new
    manifest version, and the editor opened again reads it back as class ids."""
    api = service.api
    rig = drawn_rig(api, "two-classes", W, H, masks=True, classes=["monkey-a", "monkey-b"])
    classes = api.get(f"/api/rigs/{rig}").json()["classes"]
    colours = {c["id"]: [int(c["color"][k:k + 2], 16) for k in (1, 3, 5)] for c in classes}
    class_map = np.zeros((H, W), np.uint8)
    class_map[PREDICTED] = 2
    class_map[10:30, 10:40] = 1
    by_class = run_with_prediction(api, rig, class_map, name="class-map")  # a prediction of class ids
    bad = run_with_prediction(api, rig, np.where(class_map == 2, 7, class_map).astype(np.uint8), name="bad")
    run = run_with_prediction(api, rig)  # a 0/255 prediction: says subject, not which class
    before = api.get(f"/api/rigs/{rig}/manifest").json()
    page.goto(f"{service.url}/#/rigs/{rig}/edit/cam01/0?run={run['id']}")
    page.wait_for_function("() => document.getElementById('editor-canvas')?.dataset.source === 'run:%d'" % run["id"])
    page.wait_for_selector("main[data-loaded]")
    predicted = int(np.zeros((H, W), bool)[PREDICTED].size)
    wait_state(page, classId=1, classPixels=json.dumps({"1": predicted, "2": 0}, separators=(",", ":")))
    notice = page.inner_text("#editor-notice")
    assert "binary" in notice and "class 1 (monkey-a)" in notice, notice
    assert not unlabelled_controls(page), unlabelled_controls(page)

    # Other starts: a prediction of class ids as it is; one holding a value over K refused, naming
    # it; the binary one again, now as the picked class 2, then 1.
    def accept(dialog):  # "Start over from this mask?": a prediction is unsaved
        dialog.accept()
    page.on("dialog", accept)
    page.keyboard.press("2")
    page.select_option("#editor-source", f"run:{by_class['id']}")
    wait_state(page, source=f"run:{by_class['id']}", classPixels=json.dumps({"1": 600, "2": 3500}, separators=(",", ":")))
    assert page.inner_text("#editor-notice") == ""
    page.select_option("#editor-source", f"run:{bad['id']}")
    page.wait_for_selector("#editor-message .error, #editor-message [role=alert]")
    said = page.inner_text("#editor-message")
    assert f"run #{bad['id']}'s prediction: value 7 at (230, 150) is not a class id (0 background, 1..2)" in said, said
    page.select_option("#editor-source", f"run:{run['id']}")
    wait_state(page, source=f"run:{run['id']}", classPixels=json.dumps({"1": 0, "2": predicted}, separators=(",", ":")))
    assert "class 2 (monkey-b)" in page.inner_text("#editor-notice")
    page.focus("#editor-canvas")  # the select has the keyboard otherwise
    page.keyboard.press("1")
    wait_state(page, classId=1)
    page.select_option("#editor-source", "empty")
    wait_state(page, source="empty", classPixels=json.dumps({"1": 0, "2": 0}, separators=(",", ":")))
    page.select_option("#editor-source", f"run:{run['id']}")
    wait_state(page, source=f"run:{run['id']}", undo=0, classPixels=json.dumps({"1": predicted, "2": 0}, separators=(",", ":")))
    page.remove_listener("dialog", accept)
    page.focus("#editor-canvas")

    # The class picker: a button per class, its colour and name; keys 1..K pick.
    picks = page.locator("button.class-pick")
    assert [t.strip() for t in picks.all_inner_texts()] == ["1 monkey-a", "2 monkey-b"]
    swatches = page.evaluate("() => [...document.querySelectorAll('button.class-pick .swatch')].map((s) => getComputedStyle(s).backgroundColor)")
    assert swatches == [f"rgb({r}, {g}, {b})" for r, g, b in colours.values()]
    assert picks.nth(0).get_attribute("aria-pressed") == "true"
    fitted = view_of(page)
    page.keyboard.press("2")
    wait_state(page, classId=2)
    assert picks.nth(1).get_attribute("aria-pressed") == "true" and picks.nth(0).get_attribute("aria-pressed") == "false"
    page.keyboard.press("1")
    wait_state(page, classId=1)
    assert view_of(page)["scale"] == fitted["scale"]  # "1" picks a class here; A is one image pixel per screen pixel
    page.keyboard.press("a")
    wait_state(page, scale=1)
    page.keyboard.press("f")
    wait_state(page, scale=fitted["scale"])
    page.click("button.class-pick[data-class-id='2']")
    wait_state(page, classId=2)
    page.keyboard.press("1")
    view = view_of(page)

    # Brush class 1, polygon class 2 over part of it, eraser through both, a blob undone.
    page.keyboard.press("b")
    brush = ((40, 40), (200, 40), 8)
    stroke(page, view, brush[0], brush[1])
    wait_state(page, undo=1, classId=1)
    page.keyboard.press("2")
    page.keyboard.press("p")
    polygon = [(100, 20), (220, 30), (200, 200), (90, 180)]
    for u, v in polygon:
        click(page, view, u, v)
    page.keyboard.press("Enter")
    wait_state(page, undo=2, vertices="[]")
    page.keyboard.press("e")
    eraser = ((160, 0), (160, 239), 8)
    stroke(page, view, eraser[0], eraser[1], steps=20)
    wait_state(page, undo=3)
    page.keyboard.press("b")
    click(page, view, 20, 220)  # a class-2 blob, undone
    wait_state(page, undo=4)
    page.keyboard.press("Control+z")
    wait_state(page, undo=3, redo=1)

    expected = np.zeros((H, W), np.uint8)
    expected[PREDICTED] = 1
    expected[capsule_pixels(*brush, W, H)] = 1
    expected[polygon_pixels(polygon, W, H)] = 2
    expected[capsule_pixels(*eraser, W, H)] = 0
    counts = np.bincount(expected.ravel(), minlength=3)
    wait_state(page, classPixels=json.dumps({"1": int(counts[1]), "2": int(counts[2])}, separators=(",", ":")))
    assert counts[1] > 500 and counts[2] > 5000 and expected[40, 50] == 1 and expected[40, 120] == 2

    # Each class drawn in its colour over the image (the overlay at 45 %), background the image itself.
    image = drawn_image(W, H)[:, :, ::-1].astype(float)  # RGB
    spots = [(50, 40), (120, 100), (60, 120), (20, 220)]  # class 1, class 2, background, the undone blob
    drawn = canvas_rgb(page, view, spots)
    for (u, v), rgb in zip(spots, drawn):
        k = int(expected[v, u])
        want = image[v, u] if k == 0 else 0.55 * image[v, u] + 0.45 * np.array(colours[k])
        assert np.abs(np.array(rgb) - want).max() <= 3, ((u, v), k, rgb, want.tolist())
    page.click("#editor-help-button")
    help_text = page.inner_text("#editor-help")
    assert "1–2" in help_text and "monkey-b" in help_text and "one image pixel per screen pixel" in help_text
    page.keyboard.press("Escape")
    page.wait_for_function("() => !document.getElementById('editor-help').open")
    shot(page, "editor-two-classes")

    # Save: a new manifest version holding exactly these class ids.
    page.keyboard.press("s")
    page.wait_for_selector("#editor-saved")
    version = int(page.get_attribute("#editor-saved", "data-version"))
    assert version == before["version"] + 1 == api.get(f"/api/rigs/{rig}/manifest").json()["version"]
    entry = next(m for m in api.get(f"/api/rigs/{rig}/masks").json() if (m["camera"], m["frame"]) == ("cam01", 0))
    stored = cv2.imdecode(np.frombuffer(api.get(entry["url"]).content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert stored.dtype == np.uint8 and stored.shape == (H, W)
    wrong = np.argwhere(stored != expected)
    assert not len(wrong), f"{len(wrong)} pixels differ, e.g. (row, col) {wrong[:5].tolist()}"
    assert entry["pixels"] == int(np.count_nonzero(expected))
    assert api.get(f"/api/runs/{run['id']}").json()["manifest_hash"] == before["hash"]

    # Opened again: it starts from the stored class map, each pixel its class.
    page.goto(f"{service.url}/#/rigs/{rig}")
    page.goto(f"{service.url}/#/rigs/{rig}/edit/cam01/0")
    page.wait_for_function("() => document.getElementById('editor-canvas')?.dataset.source === 'current'")
    page.wait_for_selector("main[data-loaded]")
    wait_state(page, undo=0, dirty="false", classPixels=json.dumps({"1": int(counts[1]), "2": int(counts[2])}, separators=(",", ":")))
    assert page.locator("#editor-notice").inner_text() == ""
