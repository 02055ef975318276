"""A rig edited after a comparison was launched: the run keeps its manifest, and a real worker
trains and evaluates it on that old manifest, not on the rig as it is now (issue "Service")."""
from __future__ import annotations

import pytest

from tests.server.rigdata import loaded_rig
from tests.worker.service import TINY, wait_until_final


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)  # the store's side runs on both elsewhere
def test_a_run_trains_on_the_manifest_it_was_launched_on(api, synth_folder, workers):
    rig = loaded_rig(api, synth_folder)
    base = {k: v for k, v in TINY.items() if k not in ("name", "rig")}
    reply = api.post("/api/comparisons", json={"rig": "dome", "base_spec": base,
                                               "cells": [{"method": "no_aug", "labeled_cameras": ["cam01"]}]})
    assert reply.status_code == 201, reply.text
    run = reply.json()["runs"][0]
    launched = rig["manifest"]["hash"]
    # After the launch: the labeled camera loses every mask (training on the new manifest would
    # have no label at all), and cam02 loses its mask of frame 0 (evaluating on the new one would
    # score one cam02 view, not two).
    for camera, frame in (("cam01", 0), ("cam01", 1), ("cam02", 0)):
        assert api.delete(f"/api/rigs/dome/masks/{camera}/{frame}").status_code == 200
    now = api.get("/api/rigs/dome").json()
    assert now["manifest"]["hash"] != launched and now["masks"] == 5
    workers.start(api.server.url, "--exit-when-idle", "3")
    states = wait_until_final(api.services, [run["id"]], timeout=400)
    assert states == {run["id"]: "succeeded"}, workers.logs()
    record = api.get(f"/api/runs/{run['id']}").json()
    assert record["manifest_hash"] == launched
    per_camera = record["result"]["per_camera"]
    assert sorted(per_camera) == ["cam00", "cam02", "cam03"]  # every unlabeled view, scored on the old masks
    assert per_camera["cam02"]["views"] == 2
