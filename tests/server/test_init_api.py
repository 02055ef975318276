"""``init: "run:ID"`` through the service, over real HTTP on both backends: refused at the
comparison's creation when the run named is missing or has no checkpoint (422 naming
base_spec.init), and resolved for the worker that holds the run to the source's latest checkpoint
(``POST /api/worker/runs/{run}/init``); nobody else is answered."""
from __future__ import annotations

import pytest

from tests.server.rigdata import loaded_rig
from tests.server.snapshot import unchanged
from tests.server.test_worker_api import claim, queue_runs, register

TINY = {"preset": "tiny", "input_size": 32, "iterations": 2}


def source_with_checkpoints(api, iterations=(2, 4)) -> int:
    """A run (claimed, then its checkpoints uploaded) that others may start from."""
    source = queue_runs(api.services, 1)[0]
    worker = register(api, "source")
    lease = {"worker": worker, "attempt": claim(api, worker)["attempt"]}
    for iteration in iterations:
        reply = api.put(f"/api/worker/runs/{source}/checkpoint", content=f"weights {iteration}".encode(),
                        params={**lease, "iteration": iteration})
        assert reply.status_code == 200, reply.text
    return source


def held(api, spec: dict) -> tuple[int, dict]:
    """A run of ``spec``, claimed by a new worker: (run, lease)."""
    run = queue_runs(api.services, 1, spec={"iterations": 3, **spec})[0]
    worker = register(api, "target")
    reply = claim(api, worker)
    assert reply["run"] == run
    return run, {"worker": worker, "attempt": reply["attempt"]}


def test_the_holder_of_the_run_gets_the_source_runs_latest_checkpoint(api):
    source = source_with_checkpoints(api)
    run, lease = held(api, {"init": f"run:{source}"})
    reply = api.post(f"/api/worker/runs/{run}/init", json=lease)
    assert reply.status_code == 200, reply.text
    ref = reply.json()
    assert ref["iteration"] == 4 and ref["size"] == len(b"weights 4")
    assert api.get(ref["url"]).content == b"weights 4"  # the worker fetches it as a resume checkpoint


@pytest.mark.parametrize("spec, detail", [
    ({}, "its spec field 'init' names no run of the service"),
    ({"init": "models/ckpt.pt"}, "its spec field 'init' names no run of the service"),
    ({"init": "run:999999"}, "spec field 'init': run 999999 does not exist"),
])
def test_a_spec_naming_no_run_or_a_missing_one_is_answered_404_naming_the_field(api, spec, detail):
    run, lease = held(api, spec)
    reply = api.post(f"/api/worker/runs/{run}/init", json=lease)
    assert reply.status_code == 404 and detail in reply.json()["detail"], reply.text


def test_a_source_without_a_checkpoint_is_answered_404_naming_the_field(api):
    source = source_with_checkpoints(api, iterations=())
    run, lease = held(api, {"init": f"run:{source}"})
    reply = api.post(f"/api/worker/runs/{run}/init", json=lease)
    assert reply.status_code == 404 and reply.json()["detail"] == f"spec field 'init': run {source} has no checkpoint"


def test_only_the_worker_holding_the_run_is_answered(api):
    source = source_with_checkpoints(api)
    run, lease = held(api, {"init": f"run:{source}"})
    other = register(api, "other")
    with unchanged(api.services):
        stale = api.post(f"/api/worker/runs/{run}/init", json={"worker": other, "attempt": lease["attempt"]})
    assert stale.status_code == 409
    _, user = api.services.tokens.create("alice", "user")
    as_user = api.post(f"/api/worker/runs/{run}/init", json=lease, headers={"Authorization": f"Bearer {user}"})
    assert as_user.status_code == 403


def test_a_comparison_from_a_run_needs_that_run_and_a_checkpoint_of_it(api, synth_folder):
    loaded_rig(api, synth_folder)
    empty = source_with_checkpoints(api, iterations=())

    def create(init):
        return api.post("/api/comparisons", json={"rig": "dome", "base_spec": {**TINY, "init": init},
                                                  "methods": ["no_aug"], "labeled": [1]})

    for init, msg in ((f"run:{empty}", f"spec field 'init': run {empty} has no checkpoint (yet): nothing to start "
                                       "from"),
                      ("run:999999", "spec field 'init': run 999999 does not exist")):
        with unchanged(api.services):
            reply = create(init)
        assert reply.status_code == 422, reply.text
        assert reply.json()["detail"] == [{"loc": ["body", "base_spec", "init"], "msg": msg, "type": "spec"}]
    bad = create("run:0")
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "base_spec", "init"]
    source = source_with_checkpoints(api)
    made = create(f"run:{source}")
    assert made.status_code == 201, made.text
    assert api.services.runs.get(made.json()["runs"][0]["id"]).spec["init"] == f"run:{source}"
