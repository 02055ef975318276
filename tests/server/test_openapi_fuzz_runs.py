"""Schema fuzzing of the run side (comparisons and runs) on a store that holds them in every
state, so path parameters reach real runs and their files, not only 404s: no 5xx, and every
answer within the documented status codes, content types and schemas.

The whole OpenAPI is fuzzed by test_openapi_fuzz.py; this one spends its bounded examples
(CROSSVIEW_FUZZ_EXAMPLES, default 100, derandomized) on the deeper code of these operations.
"""
from __future__ import annotations

import io
import json
import os
import zipfile

import pytest
import requests

from crossview.server.store.predictions import PREDICTIONS_KEY, store_predictions
from crossview.server.store.worker_runs import WorkerRunStore
from tests.server.rigdata import loaded_rig

schemathesis = pytest.importorskip("schemathesis")

from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402
from schemathesis import GenerationMode  # noqa: E402
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.specs.openapi.checks import (content_type_conformance, response_schema_conformance,  # noqa: E402
                                               status_code_conformance)

EXAMPLES = int(os.environ.get("CROSSVIEW_FUZZ_EXAMPLES", "100"))
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]


def runs_in_every_state(api, synth_folder) -> tuple[int, list[int]]:
    """A comparison of four runs: succeeded (with files and predictions), running (metrics,
    recording, checkpoint), cancelled and queued."""
    loaded_rig(api, synth_folder)
    comparison = api.post("/api/comparisons", json={"rig": "dome", "methods": ["no_aug", "cross"], "labeled": [1, 2],
                                                    "base_spec": {"preset": "tiny", "iterations": 5}}).json()
    ids = [r["id"] for r in comparison["runs"]]
    services = api.services
    store = WorkerRunStore(services.db, services.blobs)
    worker = services.runs.register_worker("w")
    for run_id in ids[:2]:
        claimed = services.runs.claim(worker, lease_seconds=600)
        store.add_metrics(run_id, worker, 1, [("loss/total", i, 1.0 / (i + 1)) for i in range(3000)])
        store.add_chunk(run_id, worker, 1, 1, 0, b"rrd" * 100)
        store.add_checkpoint(run_id, worker, 1, 5, b"checkpoint")
        store.set_log_tail(run_id, worker, 1, "log\n")
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("predictions.json", json.dumps({"images": [], "annotations": []}))
    sha = store_predictions(services.db, services.blobs, services.blobs.stage_bytes(buffer.getvalue(), "application/zip"))
    services.runs.finish(ids[0], worker, 1, "succeeded", result={
        "metrics": {"iou": 0.5, "pixel_acc": 0.9}, "per_camera": {"cam01": {"iou": 0.5}}, PREDICTIONS_KEY: sha})
    services.runs.cancel(ids[2])
    return comparison["id"], ids


@pytest.mark.slow
@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE], ids=["positive", "negative"])
def test_fuzzing_the_run_side_finds_no_server_error_and_no_schema_break(api, synth_folder, mode):
    comparison, ids = runs_in_every_state(api, synth_folder)
    schema = schemathesis.openapi.from_dict(api.get("/openapi.json").json()).include(
        path_regex=r"^/api/(runs|comparisons)")
    strategies = [schema.as_strategy(mode)]
    strategies += [schema.as_strategy(mode, path_parameters={"run": run, "comparison": comparison}) for run in ids]
    session = requests.Session()
    seen: dict[str, set[int]] = {}

    @settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(case=st.one_of(strategies))
    def fuzz(case):
        response = case.call_and_validate(base_url=api.server.url, session=session, checks=CHECKS, timeout=60)
        seen.setdefault(f"{case.method} {case.path}", set()).add(response.status_code)

    fuzz()
    assert len(seen) >= 8, seen
    if mode == GenerationMode.POSITIVE:
        # Real runs were reached: some answers were not 404s.
        assert any(codes - {404, 422} for codes in seen.values()), seen
