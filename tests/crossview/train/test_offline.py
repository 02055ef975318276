"""The offline runner: a run folder with a readable recording, a checkpoint that exports masks."""
from __future__ import annotations

import json

import pytest

from tests.crossview.train.runs import tiny_spec


def test_offline_run_writes_a_readable_recording_and_exports_masks(rig_dir, tmp_path):
    import rerun as rr

    from crossview.masks.rle import decode as rle_decode
    from crossview.predict import predict_rig
    from crossview.train.checkpoint import load_checkpoint
    from crossview.train.offline import run_offline

    spec = tiny_spec(rig_dir, method="cross")
    result = run_offline(spec, tmp_path / "run", progress=False, run_id="run-test")
    summary = json.loads((tmp_path / "run" / "result.json").read_text())
    assert summary["iterations"] == spec.iterations and summary["run_id"] == "run-test"
    assert summary["metrics"]["iou"] == pytest.approx(result.metrics["overall"]["iou"])

    paths = {chunk.entity_path.strip("/") for chunk in rr.chunk.RrdReader(str(tmp_path / "run" / "run.rrd")).stream()}
    for cam in ("cam00", "cam01"):
        assert f"rig/{cam}" in paths
    assert "roi" in paths
    for kind in ("image", "prediction", "upper_bound", "prior"):
        assert any(p.endswith("/" + kind) for p in paths), kind
    assert any(p.endswith("/ground_truth") for p in paths)
    assert {"loss/total", "loss/cross", "metric/iou"} <= paths

    export = predict_rig(load_checkpoint(tmp_path / "run" / "checkpoint.pt"), rig_dir, tmp_path / "export",
                         progress=False)
    coco = json.loads((export / "predictions.json").read_text())
    assert len(coco["images"]) == 6 * 2 == len(coco["annotations"])
    first = coco["annotations"][0]
    image = coco["images"][0]
    import cv2

    png = cv2.imread(str(export / "masks" / image["file_name"]), cv2.IMREAD_GRAYSCALE) > 0
    assert png.shape == (72, 96)
    assert (rle_decode(first["segmentation"]) == png).all() and first["area"] == int(png.sum())


def test_an_offline_run_resumes_from_its_checkpoint_to_the_same_end(rig_dir, tmp_path, monkeypatch):
    """run_offline(resume=True) continues a cancelled run from its checkpoint, priors included,
    to the same final losses as the uninterrupted run."""
    from crossview.train import offline

    spec = tiny_spec(rig_dir, method="prior", labeled_cameras=["cam00"], iterations=8, checkpoint_interval=4)
    full = offline.run_offline(spec, tmp_path / "full", progress=False)

    stops = iter([False] * 4 + [True] * 100)  # cancelled after 4 iterations, the checkpoint at 4 written
    real_callbacks = offline.Callbacks
    monkeypatch.setattr(offline, "Callbacks", lambda **kw: real_callbacks(**kw, should_stop=lambda: next(stops)))
    cancelled = offline.run_offline(spec, tmp_path / "part", progress=False)
    monkeypatch.undo()
    assert cancelled.cancelled and cancelled.iterations_done == 4
    resumed = offline.run_offline(spec, tmp_path / "part", resume=True, progress=False)
    assert [r["iteration"] for r in resumed.losses] == [5, 6, 7, 8]
    assert resumed.losses == full.losses[4:]
