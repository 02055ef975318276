"""End to end on loopback, on SQLite and Postgres: a real uvicorn, a synthetic rig uploaded
through the API, a 3-method x 2-count grid of tiny runs, two real worker processes. Every run
succeeds, is claimed exactly once (the claim log), and its recording opens with rerun's reader
holding the entities of docs/recordings.md. Also: many workers, many runs, each run once."""
from __future__ import annotations

import pytest

from tests.server.rigdata import loaded_rig, rig_json
from tests.worker.service import (assert_series_complete, expected_entities, queue_runs, read_recording,
                                  store_of, view_kinds, wait_until_final)




@pytest.fixture
def short_lease(settings):
    return settings.model_copy(update={"lease_seconds": 6.0, "lease_sweep_seconds": 0.2})


@pytest.fixture
def wapi(short_lease):
    from tests.server.conftest import serving

    with serving(short_lease) as client:
        yield client


def test_comparison_grid_trains_on_two_workers(wapi, synth_folder, workers):
    rig = loaded_rig(wapi, synth_folder)
    cameras = [c["name"] for c in rig_json(synth_folder)["cameras"]]
    cells = [(m, cameras[:k]) for m in ("no_aug", "prior", "cross") for k in (2, 3)]
    runs = queue_runs(wapi.services, rig, cells)
    for _ in range(2):
        workers.start(wapi.server.url, "--exit-when-idle", "3")
    states = wait_until_final(wapi.services, runs)
    assert states == {r: "succeeded" for r in runs}, workers.logs()
    log = store_of(wapi.services).claim_log()
    assert sorted(r for r, *_ in log) == sorted(runs), log  # one claim per run
    assert {outcome for *_, outcome in log} == {"succeeded"}
    assert len({w for _, _, w, _ in log}) == 2, "both workers should have trained"
    for run, (method, labeled) in zip(runs, cells):
        record = wapi.services.runs.get(run)
        assert record.result["labeled_cameras"] == labeled and record.result["method"] == method
        assert set(record.result["metrics"]) >= {"iou", "pixel_acc"}
        assert_series_complete(wapi.services, run, 10)
        ids, entities, segments = read_recording(wapi.services, run)
        assert ids == [str(run)] and segments == 1
        assert entities >= expected_entities(cameras, method), sorted(entities)
        kinds = {"image", "prediction", "upper_bound", "frame"} | ({"prior"} if method != "no_aug" else set())
        assert view_kinds(entities) >= kinds | {"ground_truth"}, sorted(entities)


def test_four_workers_forty_runs_each_executes_once(wapi, synth_folder, workers):
    rig = loaded_rig(wapi, synth_folder)
    spec = {"iterations": 2, "eval_interval": 2, "log_interval": 2, "checkpoint_interval": 2, "record_views": 1}
    runs = queue_runs(wapi.services, rig, [("no_aug", ["cam00", "cam01"])] * 40, spec=spec)
    for _ in range(4):
        workers.start(wapi.server.url, "--exit-when-idle", "3")
    states = wait_until_final(wapi.services, runs, timeout=400)
    assert states == {r: "succeeded" for r in runs}, workers.logs()
    log = store_of(wapi.services).claim_log()
    assert sorted(r for r, *_ in log) == sorted(runs)  # exactly one claim each
    assert {outcome for *_, outcome in log} == {"succeeded"} and {a for _, a, _, _ in log} == {1}
    assert len({w for _, _, w, _ in log}) >= 2
    for run in runs:
        assert_series_complete(wapi.services, run, 2)
