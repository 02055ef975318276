"""Predictions back out over REST (issue 22): a real server, a real worker that trains a tiny run
to the end and uploads its predictions; ``GET /api/runs/{id}/predictions?format=`` in every
format reads back through crossview's readers to the stored masks (bit for bit, polygons within
crossview/masks/polygons.py's tolerance: 0 pixels through pycocotools), the same bytes as
``crossview export`` of the downloaded zip, and each uploaded back to the rig
(``POST /api/rigs/{rig}/masks``) stores exactly the predicted masks; today's default and ``coco`` answers are unchanged;
a bad ``format`` or option is a 422 naming it."""
from __future__ import annotations

import io
import json
import subprocess
import sys
import zipfile

import pytest

from crossview.masks.cvat import read_cvat
from crossview.masks.export import zip_views
from crossview.masks.labelstudio import read_labelstudio
from tests.crossview.masks.shapes import rendered
from tests.crossview.masks.test_export import coco_masks
from tests.server.rigdata import loaded_rig, stored_masks
from tests.worker.service import queue_runs, wait_until_final

LIMITS = dict(max_pixels=1 << 20, max_parse_bytes=1 << 24)
SPEC = {"iterations": 2, "eval_interval": 2, "log_interval": 2, "checkpoint_interval": 2, "record_views": 1}


# The exports read a blob and write bytes: nothing of them differs between databases (SQLite only).
@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_a_finished_runs_predictions_go_out_in_every_format_and_read_back(api, synth_folder, workers, tmp_path):
    rig = loaded_rig(api, synth_folder)
    (run,) = queue_runs(api.services, rig, [("no_aug", ["cam00", "cam01"])], spec=SPEC)
    workers.start(api.server.url, "--exit-when-idle", "3")
    assert wait_until_final(api.services, [run]) == {run: "succeeded"}, workers.logs()
    path = f"/api/runs/{run}/predictions"

    stored = api.get(path)
    assert stored.status_code == 200 and stored.headers["content-type"] == "application/zip"
    assert api.get(path, params={"format": "png"}).content == stored.content  # png is the stored zip
    with zipfile.ZipFile(io.BytesIO(stored.content)) as archive:
        truth = {(c, f): m for c, f, m in zip_views(archive, 1 << 20)}
        assert api.get(path, params={"format": "coco"}).content == archive.read("predictions.json")  # unchanged
    assert len(truth) == 8 and any(m.any() for m in truth.values())
    (tmp_path / "predictions.zip").write_bytes(stored.content)

    pattern = "{camera}/frame_{frame}.PNG"
    names = {f"{c}/frame_{f:06d}.PNG": m for (c, f), m in truth.items()}
    for fmt in ("coco-rle", "coco-polygons", "cvat", "labelstudio"):
        reply = api.get(path, params={"format": fmt, "category": "monkey", "name_pattern": pattern})
        assert reply.status_code == 200, (fmt, reply.text)
        assert reply.headers["content-type"].startswith("application/xml" if fmt == "cvat" else "application/json")
        assert f'filename="run-{run}-predictions-{fmt}.' in reply.headers["content-disposition"]
        if fmt.startswith("coco"):
            got = coco_masks(reply.content)
            assert set(got) == set(names)
            for name, mask in names.items():
                assert (got[name] is None) is (not mask.any()) and (got[name] is None or (got[name] == mask).all())
        else:
            reader = read_cvat if fmt == "cvat" else read_labelstudio
            images = reader(reply.content, fmt, **LIMITS)
            assert sorted(i.source for i in images) == sorted(names)
            for image in images:
                assert image.annotated is bool(names[image.source].any())
                assert not image.annotated or (rendered(image, "monkey") == names[image.source]).all()
        # and back in: the file uploaded to the rig as its labeling tool would send it after a
        # correction round stores exactly the predicted masks (a view predicted empty stays unlabeled)
        before = stored_masks(api, rig["id"])
        name = {"cvat": "annotations.xml", "labelstudio": "project.json"}.get(fmt, "instances_default.json")
        back = api.post(f"/api/rigs/{rig['id']}/masks", files=[("files", (name, reply.content))],
                        data={"category": "monkey", "name_pattern": pattern})
        assert back.status_code == 200, (fmt, back.text)
        after = stored_masks(api, rig["id"])
        for view, mask in truth.items():
            expected = mask if mask.any() else before.get(view)
            assert (after.get(view) is None) is (expected is None), (fmt, view)
            assert expected is None or (after[view] == expected).all(), (fmt, view, int((after[view] != expected).sum()))
        # the same bytes offline, from the downloaded zip
        out = tmp_path / f"offline.{fmt}"
        done = subprocess.run([sys.executable, "-m", "crossview", "export", str(tmp_path / "predictions.zip"),
                               "--format", fmt, "--out", str(out), "--category", "monkey", "--name-pattern", pattern],
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        if fmt != "labelstudio":  # its model_version names the run when the server writes it
            assert out.read_bytes() == reply.content, fmt
        else:
            assert [t["data"] for t in json.loads(out.read_bytes())] == [t["data"] for t in json.loads(reply.content)]

    # and `crossview export --run` asks the server for the same file
    done = subprocess.run([sys.executable, "-m", "crossview", "export", "--run", str(run), "--server", api.server.url,
                           "--format", "cvat", "--out", str(tmp_path / "remote.xml"), "--category", "monkey",
                           "--name-pattern", pattern], capture_output=True, text=True, timeout=300,
                          env={**__import__("os").environ, "CROSSVIEW_TOKEN": ""})
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "remote.xml").read_bytes() == (tmp_path / "offline.cvat").read_bytes()

    bad = api.get(path, params={"format": "tiff"})
    assert bad.status_code == 422
    (error,) = bad.json()["detail"]
    assert (error["loc"], error["input"]) == (["query", "format"], "tiff")
    assert error["msg"] == ("Input should be 'zip', 'png', 'coco', 'coco-rle', 'coco-polygons', 'cvat' or "
                            "'labelstudio'")
    refused = api.get(path, params={"format": "cvat", "name_pattern": "{camera}.png"})
    assert (refused.status_code, refused.json()) == (422, {"detail": "name_pattern: '{camera}.png': expected "
                                                                     "{camera} and {frame} once each"})
    refused = api.get(path, params={"format": "cvat", "category": "x" * 201})
    assert refused.status_code == 422 and refused.json()["detail"][0]["loc"] == ["query", "category"]
    assert api.get("/api/runs/999999/predictions", params={"format": "cvat"}).status_code == 404
