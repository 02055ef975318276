"""End to end on loopback (the grid on SQLite; the many workers on SQLite and Postgres): a real
uvicorn, ``crossview push`` of a synthetic rig, a 3-method x 2-count comparison of tiny runs, two
real worker processes. Every run succeeds, is claimed exactly once (the claim log), the results
table is complete, and every ``recording.rrd`` downloads and opens with rerun's reader holding the
entities of docs/recordings.md. Also: many workers, many runs, each run once."""
from __future__ import annotations

import io
import subprocess
import sys
import zipfile

import pytest

from tests.server.conftest import sqlite_only
from tests.server.rigdata import loaded_rig, rig_json
from tests.worker.service import (TINY, assert_series_complete, open_recording, expected_entities, queue_runs,
                                  store_of, view_kinds, wait_until_final)


@pytest.fixture
def wapi(settings):
    from tests.server.conftest import serving

    # No lease may lapse here (each run is claimed once): generous on a loaded machine.
    with serving(settings, lease_seconds=60.0, lease_sweep_seconds=0.5) as client:
        yield client


def push(url: str, folder) -> int:
    done = subprocess.run([sys.executable, "-m", "crossview.cli", "push", str(folder), "--server", url],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return int(done.stdout.split()[-1])


@sqlite_only("the whole pipeline's test (push, a grid, two workers, Table 1, recordings, predictions); its store "
             "rules are held on Postgres by test_four_workers_forty_runs_each_executes_once (concurrent claims, one "
             "each), tests/server/test_comparisons_api.py (Table 1 as runs finish) and tests/server/test_runs_api.py "
             "(a recording uploaded in pieces, served and read back)")
def test_comparison_grid_trains_on_two_workers(wapi, synth_folder, workers, tmp_path):
    rig = push(wapi.server.url, synth_folder)
    cameras = [c["name"] for c in rig_json(synth_folder)["cameras"]]
    base = {k: v for k, v in TINY.items() if k not in ("name", "rig")}
    reply = wapi.post("/api/comparisons", json={"rig": str(rig), "base_spec": base, "label_pool": "all",
                                                "methods": ["no_aug", "prior", "cross"], "labeled": [2, 3]})
    assert reply.status_code == 201, reply.text
    comparison = reply.json()
    runs = [r["id"] for r in comparison["runs"]]
    assert len(runs) == 6
    for _ in range(2):  # no warm-up: the lease is 60 s (wapi), and what is asserted is claims and files
        workers.start(wapi.server.url, "--exit-when-idle", "3", warm_up=False)
    states = wait_until_final(wapi.services, runs)
    assert states == {r: "succeeded" for r in runs}, workers.logs()
    log = store_of(wapi.services).claim_log()
    assert sorted(r for r, *_ in log) == sorted(runs), log  # one claim per run
    assert {outcome for *_, outcome in log} == {"succeeded"}
    assert len({w for _, _, w, _ in log}) == 2, "both workers should have trained"
    results = wapi.get(f"/api/comparisons/{comparison['id']}/results").json()
    assert results["complete"] is True and len(results["cells"]) == 6
    assert all(v is not None for row in results["rows"] for v in row["iou"] + row["pixel_acc"])
    for run in runs:
        record = wapi.get(f"/api/runs/{run}").json()
        method = record["method"]
        assert_series_complete(wapi.services, run, TINY["iterations"])
        download = wapi.get(f"/api/runs/{run}/recording.rrd")
        assert download.status_code == 200, download.text
        path = tmp_path / f"run-{run}.rrd"
        path.write_bytes(download.content)
        ids, entities = open_recording(path)
        assert ids == [str(run)]
        assert entities >= expected_entities(cameras, method), sorted(entities)
        kinds = {"image", "prediction", "upper_bound", "frame"} | ({"prior"} if method != "no_aug" else set())
        assert view_kinds(entities) >= kinds | {"ground_truth"}, sorted(entities)
        predictions = wapi.get(f"/api/runs/{run}/predictions")
        assert predictions.status_code == 200, predictions.text
        with zipfile.ZipFile(io.BytesIO(predictions.content)) as archive:
            names = set(archive.namelist())
        assert "predictions.json" in names and f"masks/{cameras[0]}/000000.png" in names


def test_four_workers_forty_runs_each_executes_once(wapi, synth_folder, workers):
    rig = loaded_rig(wapi, synth_folder)
    spec = {"iterations": 2, "eval_interval": 2, "log_interval": 2, "checkpoint_interval": 2, "record_views": 1}
    runs = queue_runs(wapi.services, rig, [("no_aug", ["cam00", "cam01"])] * 40, spec=spec)
    for _ in range(4):  # no warm-up: four of them on two cores took most of the test; the lease is 60 s
        workers.start(wapi.server.url, "--exit-when-idle", "3", warm_up=False)
    states = wait_until_final(wapi.services, runs, timeout=400)
    assert states == {r: "succeeded" for r in runs}, workers.logs()
    log = store_of(wapi.services).claim_log()
    assert sorted(r for r, *_ in log) == sorted(runs)  # exactly one claim each
    assert {outcome for *_, outcome in log} == {"succeeded"} and {a for _, a, _, _ in log} == {1}
    assert len({w for _, _, w, _ in log}) >= 2
    for run in runs:
        assert_series_complete(wapi.services, run, 2)
