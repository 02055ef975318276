"""``crossview push``, ``compare --server`` and ``pull`` as real processes against a real server on
loopback. The runs are finished through the stores, as a worker would (tests/worker trains them)."""
from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import time
import zipfile

import pytest

from crossview.server.store.predictions import PREDICTIONS_KEY, store_predictions
from crossview.server.store.worker_runs import WorkerRunStore
from tests.server.rigdata import rig_json



def crossview(*args: str, **kwargs) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "crossview.cli", *args], capture_output=True, text=True,
                          timeout=300, env=env, **kwargs)


def finish(services, run_id: int, iou: float, *, files: bool = False) -> None:
    worker = services.runs.register_worker(f"w{run_id}")
    claimed = services.runs.claim(worker, lease_seconds=60)
    assert claimed.id == run_id
    result = {"metrics": {"iou": iou, "pixel_acc": 0.9, "iou_full": iou, "pixel_acc_full": 0.9, "views": 2},
              "per_camera": {}}
    if files:
        store = WorkerRunStore(services.db, services.blobs)
        store.add_chunk(run_id, worker, 1, 1, 0, b"rrd-bytes")
        store.add_checkpoint(run_id, worker, 1, 5, b"checkpoint-bytes")
        store.set_log_tail(run_id, worker, 1, "done\n")
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w") as archive:
            archive.writestr("masks/cam00/000000.png", b"png")
            archive.writestr("predictions.json", json.dumps({"images": [], "annotations": []}))
        result[PREDICTIONS_KEY] = store_predictions(services.db, services.blobs,
                                                    services.blobs.stage_bytes(buffer.getvalue(), "application/zip"))
    services.runs.finish(run_id, worker, 1, "succeeded", result=result)


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)  # the API itself is tested on both
def test_push_compare_wait_and_pull_against_a_server(api, synth_folder, tmp_path):
    from crossview.compare import format_table, grid_specs, label_pool
    from crossview.train.spec import ExperimentSpec

    url = api.server.url
    pushed = crossview("push", str(synth_folder), "--server", url, "--name", "dome", "--batch", "3")
    assert pushed.returncode == 0, pushed.stderr
    rig_id = int(pushed.stdout.strip())
    rig = api.get(f"/api/rigs/{rig_id}").json()
    assert (rig["name"], rig["cameras"], rig["frames"], rig["images"], rig["masks"]) == ("dome", 4, 2, 8, 8)
    assert rig["roi"] == rig_json(synth_folder)["roi"]
    assert "\r" not in pushed.stderr and "push dome" not in pushed.stderr  # no bar: stderr is not a terminal

    again = crossview("push", str(synth_folder), "--server", url, "--name", "dome")
    assert again.returncode == 1  # a failure, not a usage error (docs/service.md "Command-line conventions")
    assert again.stderr.strip().splitlines()[-1] == ("crossview push: error: create rig 'dome': the server answered "
                                                     "409: name: a rig named 'dome' exists")

    submit = ["compare", "--server", url, "--rig", "dome", "--methods", "no_aug,cross", "--labeled", "1,2",
              "--preset", "tiny", "--iterations", "5", "--size", "32"]
    bad = crossview(*[("1,3" if a == "1,2" else a) for a in submit])
    assert bad.returncode == 1
    assert bad.stderr.strip().splitlines()[-1] == (
        "crossview compare: error: submit the comparison on rig 'dome': the server answered 422: "
        "labeled.1: labeled: 3 labeled views requested but the label pool has 2 cameras")
    assert api.get("/api/comparisons").json()["comparisons"] == []

    out = tmp_path / "table"
    waiting = subprocess.Popen([sys.executable, "-m", "crossview.cli", *submit, "--wait", "--poll", "0.2",
                                "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not api.get("/api/comparisons").json()["comparisons"]:
            assert time.monotonic() < deadline and waiting.poll() is None, waiting.communicate()
            time.sleep(0.2)
        comparison = api.get("/api/comparisons").json()["comparisons"][0]
        names = [c["name"] for c in rig_json(synth_folder)["cameras"]]
        local = grid_specs(ExperimentSpec(rig="x", labeled_count=1, preset="tiny", iterations=5, input_size=32),
                           names, ["no_aug", "cross"], [1, 2], label_pool(names, "half"))
        assert [r["labeled_cameras"] for r in comparison["runs"]] == [s.labeled_cameras for s in local]
        spec = api.get(f"/api/runs/{comparison['runs'][0]['id']}").json()["spec"]
        assert (spec["preset"], spec["iterations"], spec["input_size"]) == ("tiny", 5, 32)
        ious = {}
        for k, run in enumerate(comparison["runs"]):
            ious[(run["method"], run["labeled"])] = 0.5 + k / 10
            finish(api.services, run["id"], 0.5 + k / 10, files=k == 0)
        stdout, stderr = waiting.communicate(timeout=120)
    finally:
        if waiting.poll() is None:
            waiting.kill()
    assert waiting.returncode == 0, stderr
    rows = [{"method": m, "labeled": k, "iou": v, "pixel_acc": 0.9} for (m, k), v in ious.items()]
    assert stdout.splitlines() == [str(comparison["id"]), *format_table(rows, ["no_aug", "cross"], [1, 2]).splitlines()]
    assert json.loads((out / "results.json").read_text())["complete"] is True
    assert (out / "results.png").read_bytes().startswith(b"\x89PNG")

    first = comparison["runs"][0]["id"]
    pulled = crossview("pull", str(first), "--server", url, "--out", str(tmp_path / "run"))
    assert pulled.returncode == 0, pulled.stderr
    folder = tmp_path / "run"
    assert json.loads((folder / "spec.json").read_text()) == api.get(f"/api/runs/{first}").json()["spec"]
    assert json.loads((folder / "result.json").read_text())["metrics"]["iou"] == 0.5
    assert (folder / "run.rrd").read_bytes() == b"rrd-bytes"
    assert (folder / "checkpoint.pt").read_bytes() == b"checkpoint-bytes"
    assert (folder / "log.txt").read_text() == "done\n"
    assert (folder / "predictions" / "masks" / "cam00" / "000000.png").read_bytes() == b"png"
    assert json.loads((folder / "predictions" / "predictions.json").read_text()) == {"images": [], "annotations": []}
    assert sorted(p.name for p in folder.iterdir()) == ["checkpoint.pt", "log.txt", "metrics.json", "predictions",
                                                        "result.json", "run.json", "run.rrd", "spec.json"]
    # A run with less produced: what it lacks is named and skipped.
    second = comparison["runs"][1]["id"]
    missing = crossview("pull", "999", "--server", url, "--out", str(tmp_path / "none"))
    assert missing.returncode == 1
    assert missing.stderr.strip().splitlines()[-1] == ("crossview pull: error: read run 999: the server answered "
                                                       "404: run 999 not found")
    partial = crossview("pull", str(second), "--server", url, "--out", str(tmp_path / "second"))
    assert partial.returncode == 0, partial.stderr
    assert "recording: none (run " in partial.stderr and "predictions: none (run " in partial.stderr


def test_push_refuses_a_folder_without_rig_json(tmp_path):
    done = crossview("push", str(tmp_path), "--server", "http://127.0.0.1:9")
    assert done.returncode == 1
    assert done.stderr.strip().splitlines()[-1] == f"crossview push: error: {tmp_path} has no rig.json"
