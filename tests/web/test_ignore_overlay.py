"""The rig page shows a view's ignored pixels (issue 22) hatched in grey over its mask overlay,
and the upload panel sends a rig folder's ``<frame>.ignore.png`` as an ignore mask."""
from __future__ import annotations

import cv2
import numpy as np

from tests.server.rigdata import write_synth_rig
from tests.web.conftest import shot


def test_ignored_pixels_are_hatched_grey_on_the_rig_page(service, page, tmp_path):
    folder = write_synth_rig(tmp_path / "rig")
    api = service.api
    rig = api.post("/api/rigs", json={"name": "voids"}).json()["id"]
    with open(folder / "rig.json", "rb") as fh:
        assert api.post(f"/api/rigs/{rig}/calibration", files=[("files", ("rig.json", fh.read()))]).status_code == 200
    image = (folder / "images" / "cam00" / "000000.png").read_bytes()
    assert api.post(f"/api/rigs/{rig}/frames", files=[("files", ("i.png", image))],
                    data={"camera": ["cam00"], "frame": ["0"]}).status_code == 200
    subject = cv2.imread(str(folder / "masks" / "cam00" / "000000.png"), cv2.IMREAD_GRAYSCALE) > 0
    ignore = np.zeros_like(subject)
    ignore[: subject.shape[0] // 2] = True
    png = lambda m: cv2.imencode(".png", m.astype(np.uint8) * 255)[1].tobytes()  # noqa: E731
    reply = api.post(f"/api/rigs/{rig}/masks", files=[("files", ("m.png", png(subject))), ("files", ("v.png", png(ignore)))],
                     data={"camera": ["cam00", "cam00"], "frame": ["0", "0"], "kind": ["mask", "ignore"]})
    assert reply.status_code == 200, reply.text

    page.goto(f"{service.url}/#/rigs/{rig}")
    page.wait_for_selector("table.frames canvas.overlay[data-drawn]", state="attached")
    assert page.locator("table.frames td.masked .badge").inner_text() == "mask + ignored"
    counts = page.evaluate("""() => {
      const c = document.querySelector('table.frames canvas.overlay');
      const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
      let grey = 0, red = 0, greyBelow = 0;
      for (let i = 0; i < d.length; i += 4) {
        const row = Math.floor(i / 4 / c.width);
        if (d[i + 3] && d[i] === d[i + 1] && d[i + 1] === d[i + 2]) { grey++; if (row >= c.height / 2) greyBelow++; }
        else if (d[i + 3] && d[i] === 255) red++;
      }
      return { grey, red, greyBelow, width: c.width, height: c.height };
    }""")
    assert counts["grey"] == counts["width"] * counts["height"] // 2 and counts["greyBelow"] == 0
    assert counts["red"] == int(subject[subject.shape[0] // 2:].sum())  # the mask where it is not ignored
    shot(page, "ignore-overlay")

    # The upload panel's reading of a rig folder: the ignore file is its own kind, after the masks.
    kinds = page.evaluate("""async () => {
      const { classify } = await import('/static/js/upload.js');
      const f = (p) => ({ name: p.split('/').pop(), relativePath: p });
      return ['rig/masks/cam00/000012.ignore.png', 'rig/masks/cam00/000012.png']
        .map((p) => { const e = classify(f(p)); return [e.kind, e.camera, e.frame, e.problem]; });
    }""")
    assert kinds == [["ignore", "cam00", 12, None], ["mask", "cam00", 12, None]]
