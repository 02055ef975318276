"""The rig page of a rig of several classes (issue 25): each view's class map is overlaid with
each class in its colour (the colours the API answers) under a legend naming them; a one-class
rig's page keeps its red overlay and has no legend (tests/web/test_ignore_overlay.py)."""
from __future__ import annotations

import numpy as np

from tests.server.rigdata import write_synth_rig
from tests.support.mask_exports import palette_png
from tests.web.conftest import shot


def test_each_class_is_overlaid_in_its_colour_with_a_legend(service, page, tmp_path):
    folder = write_synth_rig(tmp_path / "rig")
    api = service.api
    rig = api.post("/api/rigs", json={"name": "pair", "classes": ["monkey-a", "monkey-b"]}).json()
    colours = {c["id"]: c["color"] for c in rig["classes"]}
    with open(folder / "rig.json", "rb") as fh:
        assert api.post(f"/api/rigs/{rig['id']}/calibration", files=[("files", ("rig.json", fh.read()))]).status_code == 200
    image = (folder / "images" / "cam00" / "000000.png").read_bytes()
    assert api.post(f"/api/rigs/{rig['id']}/frames", files=[("files", ("i.png", image))],
                    data={"camera": ["cam00"], "frame": ["0"]}).status_code == 200
    labels = np.zeros((48, 64), np.uint8)
    labels[4:24, 4:28] = 1
    labels[26:44, 30:60] = 2
    reply = api.post(f"/api/rigs/{rig['id']}/masks", files=[("files", ("m.png", palette_png(labels)))],
                     data={"camera": ["cam00"], "frame": ["0"]})
    assert reply.status_code == 200, reply.text

    page.goto(f"{service.url}/#/rigs/{rig['id']}")
    page.wait_for_selector("table.frames canvas.overlay[data-drawn]", state="attached")
    assert [t.strip() for t in page.locator(".class-legend li").all_inner_texts()] == ["monkey-a", "monkey-b"]
    counts = page.evaluate("""(colours) => {
      const c = document.querySelector('table.frames canvas.overlay');
      const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
      const rgb = (hex) => [1, 3, 5].map((k) => parseInt(hex.slice(k, k + 2), 16));
      const out = { width: c.width, height: c.height, other: 0 };
      for (const id of Object.keys(colours)) out[id] = 0;
      for (let i = 0; i < d.length; i += 4) {
        if (!d[i + 3]) continue;
        const hit = Object.entries(colours).find(([, hex]) => {
          // A translucent canvas stores premultiplied colour: read back within a few levels.
          const [r, g, b] = rgb(hex);
          return Math.abs(d[i] - r) <= 3 && Math.abs(d[i + 1] - g) <= 3 && Math.abs(d[i + 2] - b) <= 3; });
        if (hit) out[hit[0]] += 1; else out.other += 1;
      }
      return out;
    }""", colours)
    assert (counts["width"], counts["height"]) == (64, 48)  # the thumbnail of a 64x48 image is its size
    assert counts["1"] == int((labels == 1).sum()) and counts["2"] == int((labels == 2).sum())
    assert counts["other"] == 0
    # Each class's outline is opaque and its inside light: the border of a region, and where two
    # classes would touch, reads at thumbnail size (the inside lets the image show through).
    alpha = page.evaluate("""() => {
      const c = document.querySelector('table.frames canvas.overlay');
      const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
      return Array.from({ length: c.width * c.height }, (_, i) => d[4 * i + 3]);
    }""")
    alpha = np.array(alpha).reshape(48, 64)
    regions = labels > 0
    inside = regions.copy()
    inside[1:] &= labels[:-1] == labels[1:]
    inside[:-1] &= labels[1:] == labels[:-1]
    inside[:, 1:] &= labels[:, :-1] == labels[:, 1:]
    inside[:, :-1] &= labels[:, 1:] == labels[:, :-1]
    assert (alpha[regions & ~inside] == 255).all() and (alpha[inside] == 100).all() and (alpha[~regions] == 0).all()
    assert inside.sum() > 0 and (regions & ~inside).sum() > 0
    shot(page, "class-overlay")
