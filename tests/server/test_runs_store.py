"""The run store's state machine: conditional updates only, on SQLite and on Postgres."""
from __future__ import annotations

import threading
from datetime import timedelta

import pytest

from crossview.server.core.domain import Conflict
from crossview.server.store.models import utcnow
from crossview.server.store.runs import NewRun
from crossview.server.store.worker_runs import WorkerRunStore
from tests.server.holder import Holder


@pytest.fixture
def queued(services):
    """Three queued runs on one rig's first manifest."""
    rig = services.rigs.create("dome")
    manifest = services.rigs.manifest(rig.id)
    runs = services.runs.create([NewRun(rig.id, manifest.id, manifest.hash, {"method": m}, m, ["cam00"])
                                 for m in ("no_aug", "prior", "cross")])
    return [r.id for r in runs]


def test_claims_take_the_oldest_queued_run_once(services, queued):
    w1 = services.runs.register_worker("w1")
    w2 = services.runs.register_worker("w2")
    first = services.runs.claim(w1, lease_seconds=30)
    second = services.runs.claim(w2, lease_seconds=30)
    assert (first.id, first.state, first.attempt, first.lease_owner) == (queued[0], "running", 1, w1)
    assert second.id == queued[1]
    assert services.runs.claims(queued[0]) == [(1, w1, None)]


def test_concurrent_claimers_never_share_a_run(services, queued):
    more = services.runs.create([NewRun(1, 1, "h", {}, "no_aug", []) for _ in range(9)])
    all_ids = set(queued) | {r.id for r in more}
    workers = [services.runs.register_worker(f"w{i}") for i in range(4)]
    got: list[int] = []
    lock = threading.Lock()

    def take(worker):
        while (run := services.runs.claim(worker, lease_seconds=30)) is not None:
            with lock:
                got.append(run.id)

    threads = [threading.Thread(target=take, args=(w,)) for w in workers]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(got) == sorted(all_ids)
    assert all(services.runs.claims(i) and len(services.runs.claims(i)) == 1 for i in all_ids)


def test_only_the_holder_of_the_current_attempt_may_write(services, queued):
    w1, w2 = services.runs.register_worker("w1"), services.runs.register_worker("w2")
    run = services.runs.claim(w1, lease_seconds=30)
    other = f"run {run.id}: lease taken over: attempt 1 is held by worker {w1}; worker {w2} holds attempt 1 no longer"
    with pytest.raises(Conflict, match=other):
        services.runs.heartbeat(run.id, w2, run.attempt, 30)
    with pytest.raises(Conflict, match=other):
        WorkerRunStore(services.db, services.blobs).add_metrics(run.id, w2, run.attempt, [("loss", 0, 1.0)])
    with pytest.raises(Conflict, match=f"worker {w1} holds attempt 2 no longer"):
        services.runs.finish(run.id, w1, run.attempt + 1, "succeeded")
    assert services.runs.heartbeat(run.id, w1, run.attempt, 30) == "running"
    done = services.runs.finish(run.id, w1, run.attempt, "succeeded", result={"iou": 0.5})
    assert (done.state, done.result, done.lease_owner) == ("succeeded", {"iou": 0.5}, None)
    assert services.runs.claims(run.id) == [(1, w1, "succeeded")]
    with pytest.raises(Conflict):
        services.runs.finish(run.id, w1, run.attempt, "failed")


def test_a_lapsed_lease_requeues_the_run_and_locks_out_its_old_worker(services, queued):
    w1, w2 = services.runs.register_worker("w1"), services.runs.register_worker("w2")
    run = services.runs.claim(w1, lease_seconds=5)
    assert services.runs.requeue_lapsed(now=utcnow()) == []
    assert services.runs.requeue_lapsed(now=utcnow() + timedelta(seconds=6)) == [run.id]
    assert services.runs.get(run.id).state == "queued"
    again = services.runs.claim(w2, lease_seconds=30)
    assert (again.id, again.attempt) == (run.id, 2)
    with pytest.raises(Conflict):
        services.runs.heartbeat(run.id, w1, 1, 30)
    assert services.runs.claims(run.id) == [(1, w1, "lease lapsed"), (2, w2, None)]


def test_cancel_and_retry_move_only_from_their_states(services, queued):
    w = services.runs.register_worker("w")
    running = services.runs.claim(w, lease_seconds=30)
    assert services.runs.cancel(queued[1]).state == "cancelled"
    assert services.runs.cancel(running.id).state == "cancelled"
    assert services.runs.heartbeat(running.id, w, running.attempt, 30) == "cancelled"
    with pytest.raises(Conflict, match="only a queued or running run can be cancelled"):
        services.runs.cancel(running.id)
    with pytest.raises(Conflict, match="only a failed or cancelled run can be retried"):
        services.runs.retry(queued[2])
    assert services.runs.retry(running.id).state == "queued"


def test_metric_points_are_idempotent_by_run_name_and_iteration(services, queued):
    held = Holder(services)
    assert held.run == queued[0]
    assert held.metrics([("loss", 0, 1.0), ("loss", 1, 0.5)]) == 2
    assert held.metrics([("loss", 1, 9.0), ("loss", 2, 0.25), ("iou", 2, 0.7)]) == 2
    assert services.runs.metrics(queued[0]) == {"iou": [(2, 0.7)], "loss": [(0, 1.0), (1, 0.5), (2, 0.25)]}
    assert services.runs.metrics(queued[0], ["iou"]) == {"iou": [(2, 0.7)]}
