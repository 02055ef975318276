"""Faults, with real worker processes on a real uvicorn: a worker SIGKILLed mid-run, a server
restarted mid-run, a run cancelled while it trains, a worker whose lease was taken over (it was
paused past its lease), and SIGTERM. Each asserts the metric series is complete with no
duplicates; the resumed runs' final metrics equal an uninterrupted run's to the last digit."""
from __future__ import annotations

import signal
import time

import httpx
import pytest

from tests.server.conftest import serving, sqlite_only
from tests.server.rigdata import loaded_rig
from tests.support.servers import free_port, serve_process
from tests.worker.service import (assert_series_complete, metric_series, queue_runs, read_recording, store_of,
                                  wait_for, wait_until_final)

LABELED = ["cam00", "cam01"]
LONG = {"iterations": 30, "checkpoint_interval": 4, "eval_interval": 10, "log_interval": 10}


@pytest.fixture
def wapi(settings):
    # Short enough that a paused worker's lease lapses within a test, long enough that a working
    # worker's does not: with 3 s (a heartbeat a second) the second worker of the takeover test
    # lost its lease too once on a loaded machine (claim log: lapsed, lapsed, succeeded).
    with serving(settings, lease_seconds=6.0, lease_sweep_seconds=0.2) as client:
        yield client


def checkpoint_at_least(services, run: int, iteration: int):
    latest = store_of(services).latest_checkpoint(run)
    return latest is not None and latest.iteration >= iteration


def train_until_checkpoint(wapi, synth_folder, workers, method: str, iteration: int, *worker_args: str):
    """Two identical LONG runs of ``method`` on the loaded rig, the run and its uninterrupted
    reference, and a worker that has trained the run to a checkpoint at ``iteration``:
    (run, reference, the worker's process)."""
    rig = loaded_rig(wapi, synth_folder)
    run, reference = queue_runs(wapi.services, rig, [(method, LABELED)] * 2, spec=LONG)
    worker = workers.start(wapi.server.url, *worker_args)
    wait_for(lambda: checkpoint_at_least(wapi.services, run, iteration), 120, f"a checkpoint at iteration {iteration}")
    return run, reference, worker


def assert_equals_reference(services, run: int, reference: int) -> None:
    """The interrupted run's final metrics (to the last digit) and its complete metric series are the
    uninterrupted reference's."""
    assert services.runs.get(run).result["metrics"] == services.runs.get(reference).result["metrics"]
    assert assert_series_complete(services, run, 30) == assert_series_complete(services, reference, 30)


@sqlite_only("the rule is the worker's: a run resumed from its last checkpoint by another worker ends with "
             "the uninterrupted run's metrics; the lapse and requeue it relies on are the store's, held on "
             "Postgres by test_worker_whose_lease_was_taken_over_gives_the_run_up here and by "
             "tests/server/test_worker_api.py and test_runs_store.py")
def test_sigkilled_worker_run_resumes_elsewhere_with_equal_metrics(wapi, synth_folder, workers):
    # Two identical runs: the first is killed mid-way and resumed, the second runs uninterrupted.
    killed, reference, first = train_until_checkpoint(wapi, synth_folder, workers, "cross", 8)
    first.send_signal(signal.SIGKILL)
    first.wait()
    stored_before = {name: len(points) for name, points in metric_series(wapi.services, killed).items()}
    assert stored_before["loss/total"] < 30
    workers.start(wapi.server.url, "--exit-when-idle", "5")
    states = wait_until_final(wapi.services, [killed, reference])
    assert states == {killed: "succeeded", reference: "succeeded"}, workers.logs()
    log = store_of(wapi.services).claim_log(killed)
    assert [(a, o) for _, a, _, o in log] == [(1, "lease lapsed"), (2, "succeeded")]
    assert log[0][2] != log[1][2]  # another worker resumed it
    assert_equals_reference(wapi.services, killed, reference)
    resumed, uninterrupted = wapi.services.runs.get(killed), wapi.services.runs.get(reference)
    assert resumed.result["final_losses"] == uninterrupted.result["final_losses"]
    ids, entities, segments = read_recording(wapi.services, killed)
    assert ids == [str(killed)] and segments == 2 and {"rig/cam02/prediction", "loss/total"} <= entities


@sqlite_only("the rule is the worker's: it sees the cancel in a heartbeat's reply and stops within one heartbeat; "
             "the heartbeat carrying the cancel is the store's, held on Postgres by tests/server/test_worker_api.py "
             "(test_heartbeat_renews_and_carries_cancellation)")
def test_cancelled_run_stops_within_one_heartbeat(wapi, synth_folder, workers):
    rig = loaded_rig(wapi, synth_folder)
    forever = {"iterations": 100000, "checkpoint_interval": 50, "eval_interval": 100000, "log_interval": 100000}
    long_run = queue_runs(wapi.services, rig, [("no_aug", LABELED)], spec=forever)[0]
    next_run = queue_runs(wapi.services, rig, [("no_aug", LABELED)])[0]
    proc = workers.start(wapi.server.url, "--exit-when-idle", "5")
    wait_for(lambda: len(metric_series(wapi.services, long_run).get("loss/total", [])) >= 3, 120, "3 iterations")
    heartbeat = wapi.services.settings.lease_seconds / 3
    cancelled_at = time.monotonic()
    wapi.services.runs.cancel(long_run)
    wait_for(lambda: "cancelled by the server" in workers.log(proc), heartbeat + 2, "the worker to see the cancel")
    seen_after = time.monotonic() - cancelled_at
    assert seen_after <= heartbeat + 1.0, seen_after
    wait_for(lambda: "stopped after iteration" in workers.log(proc), 10, "the worker to stop")
    assert wait_until_final(wapi.services, [long_run, next_run]) == {long_run: "cancelled", next_run: "succeeded"}
    record = wapi.services.runs.get(long_run)
    assert record.state == "cancelled" and record.result is None and record.error is None
    assert [o for *_, o in store_of(wapi.services).claim_log(long_run)] == ["cancelled"]
    points = metric_series(wapi.services, long_run)["loss/total"]
    assert [i for i, _ in points] == list(range(1, len(points) + 1))  # complete up to where it stopped


def test_worker_whose_lease_was_taken_over_gives_the_run_up(wapi, synth_folder, workers):
    run, reference, paused = train_until_checkpoint(wapi, synth_folder, workers, "prior", 4, "--exit-when-idle", "5")
    paused.send_signal(signal.SIGSTOP)  # past its lease: the server requeues the run
    try:
        wait_for(lambda: wapi.services.runs.get(run).state == "queued", 30, "the lease to lapse")
        other = workers.start(wapi.server.url, "--exit-when-idle", "5")
        # Its warm-up comes first (worker/warmup.py): 10-50 s on a loaded machine, and 60 s did not
        # cover warm-up and claim in a 4-worker suite on a machine with 15% steal (2026-12-21).
        wait_for(lambda: wapi.services.runs.get(run).attempt == 2, 180, "another worker to take the run")
    finally:
        paused.send_signal(signal.SIGCONT)
    first_worker = store_of(wapi.services).claim_log(run)[0][2]
    second_worker = store_of(wapi.services).claim_log(run)[1][2]
    why = (f"run {run}: lease taken over: attempt 2 is held by worker {second_worker}; "
           f"worker {first_worker} holds attempt 1 no longer")
    wait_for(lambda: "giving the run up: " + why in workers.log(paused), 30, "the paused worker to give up")
    states = wait_until_final(wapi.services, [run, reference])
    assert states == {run: "succeeded", reference: "succeeded"}, workers.logs()
    assert [(a, w, o) for _, a, w, o in store_of(wapi.services).claim_log(run)] == [
        (1, first_worker, "lease lapsed"), (2, second_worker, "succeeded")]
    assert_equals_reference(wapi.services, run, reference)
    assert other.poll() is None or other.returncode == 0


@sqlite_only("the rule is the worker's: on SIGTERM it checkpoints the iteration it stopped after and releases; "
             "a release requeuing at once is the store's, held on Postgres by tests/server/test_worker_api.py "
             "(test_release_requeues_at_once) and tests/security/test_attempts.py (a release is no lost attempt)")
def test_sigterm_checkpoints_the_current_iteration_and_releases(wapi, synth_folder, workers):
    run, reference, first = train_until_checkpoint(wapi, synth_folder, workers, "no_aug", 4)
    first.send_signal(signal.SIGTERM)
    assert first.wait(timeout=60) == 0
    assert wapi.services.runs.get(run).state == "queued"  # released at once, no lease to wait for
    stopped_at = len(metric_series(wapi.services, run)["loss/total"])
    latest = store_of(wapi.services).latest_checkpoint(run)
    assert latest.iteration == stopped_at  # the iteration it stopped after, not the last interval's
    workers.start(wapi.server.url, "--exit-when-idle", "5")
    assert wait_until_final(wapi.services, [run, reference]) == {run: "succeeded", reference: "succeeded"}
    assert [o for *_, o in store_of(wapi.services).claim_log(run)] == ["released", "succeeded"]
    assert_equals_reference(wapi.services, run, reference)


# ------------------------------------------------------------------------------ server restart
def serve_on(settings, port: int, env: dict):
    """``crossview serve`` on ``port`` (the same one again after a restart), as a context manager."""
    # --workers 0: the server's own local worker would race the test's worker for the run.
    return serve_process(settings.data_dir, settings.resolved_database_url, "--workers", "0", env=env, port=port)


@sqlite_only("the rule is the worker's: it retries an unreachable server and finishes the run on the same "
             "claim once the server is back; the claim is a committed row either backend keeps")
def test_server_restart_mid_run_worker_retries_and_the_run_finishes(settings, synth_folder, workers):
    from crossview.server.services.container import Services

    port = free_port()
    env = {"CROSSVIEW_LEASE_SECONDS": "30", "CROSSVIEW_LEASE_SWEEP_SECONDS": "0.5"}
    services = Services.open(settings)
    try:
        with serve_on(settings, port, env) as url, httpx.Client(base_url=url, timeout=60) as client:
            rig = loaded_rig(client, synth_folder)
            run = queue_runs(services, rig, [("no_aug", LABELED)], spec=LONG)[0]
            proc = workers.start(url, "--exit-when-idle", "5")
            wait_for(lambda: checkpoint_at_least(services, run, 4), 120, "a checkpoint at iteration 4")
        assert services.runs.get(run).state == "running"
        wait_for(lambda: "retrying in" in workers.log(proc), 30, "the worker to retry")
        with serve_on(settings, port, env):
            assert wait_until_final(services, [run]) == {run: "succeeded"}, workers.logs()
        assert [o for *_, o in store_of(services).claim_log(run)] == ["succeeded"]  # the same claim
        assert_series_complete(services, run, 30)
    finally:
        services.close()
