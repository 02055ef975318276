"""A run that starts from another run of the service (``init: "run:ID"``), end to end with a real
worker process on both backends: the worker resolves the source's latest checkpoint through the
API, trains from its weights (the log says which checkpoint), and a source without a checkpoint
fails the run with the spec field named."""
from __future__ import annotations

import torch

from crossview.train.checkpoint import load_checkpoint
from tests.server.rigdata import loaded_rig
from tests.worker.service import queue_runs, store_of, wait_until_final


def test_a_run_starts_from_the_latest_checkpoint_of_the_run_its_init_names(api, synth_folder, workers, tmp_path):
    rig = loaded_rig(api, synth_folder)
    source = queue_runs(api.services, rig, [("no_aug", ["cam00", "cam01"])])[0]
    workers.start(api.server.url, "--exit-when-idle", "2")
    assert wait_until_final(api.services, [source]) == {source: "succeeded"}, workers.logs()
    # A warm run of 1 iteration (checkpointed at its end) and one from a run that has no checkpoint.
    warm = queue_runs(api.services, rig, [("no_aug", ["cam00", "cam01"])],
                      spec={"init": f"run:{source}", "iterations": 1})[0]
    bare = queue_runs(api.services, rig, [("no_aug", ["cam00"])], spec={"iterations": 1})[0]
    api.services.runs.cancel(bare)  # never trained: no checkpoint
    orphan = queue_runs(api.services, rig, [("no_aug", ["cam00"])], spec={"init": f"run:{bare}", "iterations": 1})[0]
    workers.start(api.server.url, "--exit-when-idle", "2")
    states = wait_until_final(api.services, [warm, orphan])
    assert states == {warm: "succeeded", orphan: "failed"}, workers.logs()

    store = store_of(api.services)
    source_ckpt = store.latest_checkpoint(source)
    log = store.log_tail(warm)
    assert f"starts from run:{source}: its checkpoint of iteration {source_ckpt.iteration}" in log, log
    assert "optimizer, schedule and iterations start afresh" in log, log
    # One Adam step from the source's weights: close to them, unlike a fresh draw.
    (tmp_path / "s.pt").write_bytes(api.services.blobs.read_bytes(source_ckpt.sha256))
    (tmp_path / "w.pt").write_bytes(api.services.blobs.read_bytes(store.latest_checkpoint(warm).sha256))
    before = load_checkpoint(tmp_path / "s.pt")["model"]["state"]["stem.0.weight"]
    after = load_checkpoint(tmp_path / "w.pt")
    assert after["iteration"] == 1
    assert (after["model"]["state"]["stem.0.weight"] - before).abs().max() < 0.05 * before.abs().max()
    assert not torch.equal(after["model"]["state"]["stem.0.weight"], before)
    error = api.services.runs.get(orphan).error or ""
    assert f"SpecError: spec field 'init': run {bare} has no checkpoint" in error, error
