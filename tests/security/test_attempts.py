"""Issue 20, point 8: a run whose worker dies on every attempt is not requeued forever
(docs/security/attempts.md).

Each time a run's lease lapses (its worker was killed, lost its machine, or stopped renewing)
counts as a lost attempt; the sweeper requeues the run until ``CROSSVIEW_MAX_ATTEMPTS`` (default
3) attempts were lost, then fails it with an error that says so. The run's JSON shows
``lost_attempts`` and ``max_attempts``; a user's retry starts the count again. A release (a
worker stopping on SIGTERM hands the run back) is no loss.

Real servers: the app under uvicorn with a worker that claims and never heartbeats (SQLite and
Postgres: the counting is the store's), and ``crossview serve`` with real ``crossview worker``
processes SIGKILLed on each attempt (SQLite).
"""
from __future__ import annotations

import signal
from datetime import datetime

import httpx
import pytest
from pydantic import ValidationError

from tests.server.conftest import serve_process, serving, sqlite_only
from tests.server.rigdata import create_rig, loaded_rig
from tests.worker.service import WorkerProcesses, queue_runs, wait_for

LEASE = {"lease_seconds": 1.0, "lease_sweep_seconds": 0.1}


def lost_error(lost: int, cap: int, attempt: int, worker: int, at: str) -> str:
    return (f"the run's worker was lost {lost} times (max_attempts {cap}): the lease of attempt {attempt} "
            f"(worker {worker}) lapsed at {at}; retry the run to try again")


def lapsed_at(error: str) -> str:
    """The time the error names (checked to be an ISO time before the test compares the rest)."""
    at = error.rsplit(" lapsed at ", 1)[1].split(";", 1)[0]
    datetime.fromisoformat(at)
    return at


def queued(api, count: int = 1) -> list[int]:
    rig = create_rig(api)
    return queue_runs(api.services, rig, [("no_aug", ["cam00"])] * count)


def register(client, name: str = "w") -> int:
    reply = client.post("/api/worker/register", json={"name": name})
    assert reply.status_code == 201, reply.text
    return reply.json()["id"]


def claim(client, worker: int) -> dict:
    reply = client.post("/api/worker/claim", json={"worker": worker})
    assert reply.status_code == 200, reply.text
    return reply.json()


def test_a_run_whose_lease_lapses_on_every_attempt_fails_at_max_attempts(settings):
    with serving(settings, **LEASE) as api:
        run, = queued(api)
        worker = register(api)
        for attempt in (1, 2, 3):
            assert claim(api, worker)["attempt"] == attempt
            shown = api.get(f"/api/runs/{run}").json()
            assert (shown["state"], shown["lost_attempts"], shown["max_attempts"]) == ("running", attempt - 1, 3)
            # The worker never heartbeats: its lease lapses and the sweeper counts the loss.
            wait_for(lambda: api.get(f"/api/runs/{run}").json()["state"] != "running", 30, "the lease to lapse")
            shown = api.get(f"/api/runs/{run}").json()
            if attempt < 3:
                assert (shown["state"], shown["lost_attempts"], shown["error"]) == ("queued", attempt, None)
        assert (shown["state"], shown["attempt"], shown["lost_attempts"], shown["max_attempts"]) == ("failed", 3, 3, 3)
        assert shown["error"] == lost_error(3, 3, 3, worker, lapsed_at(shown["error"]))
        assert shown["lease_owner"] is None and shown["finished_at"] is not None
        listed = {r["id"]: r for r in api.get("/api/runs").json()["runs"]}[run]
        assert (listed["state"], listed["lost_attempts"], listed["max_attempts"]) == ("failed", 3, 3)
        from crossview.server.store.worker_runs import WorkerRunStore
        log = WorkerRunStore(api.services.db, api.services.blobs).claim_log(run)
        assert log == [(run, 1, worker, "lease lapsed"), (run, 2, worker, "lease lapsed"),
                       (run, 3, worker, "lease lapsed")]
        # Nothing is queued any more, and the lost worker's late writes are refused.
        assert api.post("/api/worker/claim", json={"worker": worker}).status_code == 204
        late = api.post(f"/api/worker/runs/{run}/heartbeat", json={"worker": worker, "attempt": 3})
        assert (late.status_code, late.json()["detail"]) == (409, f"run {run} is already failed")

        # A user's retry starts the count again.
        retried = api.post(f"/api/runs/{run}/retry")
        assert retried.status_code == 200, retried.text
        again = retried.json()
        assert (again["state"], again["lost_attempts"], again["error"]) == ("queued", 0, None)
        assert claim(api, worker)["attempt"] == 4
        wait_for(lambda: api.get(f"/api/runs/{run}").json()["state"] != "running", 30, "the lease to lapse")
        again = api.get(f"/api/runs/{run}").json()
        assert (again["state"], again["lost_attempts"]) == ("queued", 1)


def test_the_cap_is_the_server_s_setting_and_a_heartbeating_worker_is_never_counted(settings):
    with serving(settings, max_attempts=1, **LEASE) as api:
        run, held = queued(api, 2)
        worker = register(api)
        first = claim(api, worker)
        assert first["run"] == run
        kept = claim(api, worker)
        assert kept["run"] == held
        lease = {"worker": worker, "attempt": kept["attempt"]}

        def lapsed():  # the held run's lease is renewed meanwhile
            assert api.post(f"/api/worker/runs/{held}/heartbeat", json=lease).json()["state"] == "running"
            return api.get(f"/api/runs/{run}").json()["state"] != "running"
        wait_for(lapsed, 30, "the lease to lapse", interval=0.2)
        shown = api.get(f"/api/runs/{run}").json()
        assert (shown["state"], shown["lost_attempts"], shown["max_attempts"]) == ("failed", 1, 1)
        assert shown["error"] == lost_error(1, 1, 1, worker, lapsed_at(shown["error"]))
        still = api.get(f"/api/runs/{held}").json()
        assert (still["state"], still["lost_attempts"]) == ("running", 0)


def test_a_release_is_no_lost_attempt(settings):
    with serving(settings, **LEASE) as api:
        run, = queued(api)
        worker = register(api)
        for attempt in range(1, 6):
            assert claim(api, worker)["attempt"] == attempt
            released = api.post(f"/api/worker/runs/{run}/release", json={"worker": worker, "attempt": attempt})
            assert released.json() == {"run": run, "state": "queued"}
        shown = api.get(f"/api/runs/{run}").json()
        assert (shown["state"], shown["attempt"], shown["lost_attempts"]) == ("queued", 5, 0)


@pytest.mark.parametrize("value", [0, -1, 101])
def test_max_attempts_is_bounded(value):
    from crossview.server.core.settings import Settings

    with pytest.raises(ValidationError, match="max_attempts"):
        Settings(max_attempts=value)


@sqlite_only("the real processes' side: a SIGKILLed worker's lease lapses and the run fails after max_attempts; "
             "the counting and the failing are the store's sweeper, held on Postgres by "
             "test_a_run_whose_lease_lapses_on_every_attempt_fails_at_max_attempts above")
def test_a_worker_sigkilled_on_every_attempt_fails_the_run_at_max_attempts(settings, services, synth_folder,
                                                                          tmp_path):
    env = {"CROSSVIEW_MAX_ATTEMPTS": "2", "CROSSVIEW_LEASE_SECONDS": "2", "CROSSVIEW_LEASE_SWEEP_SECONDS": "0.2"}
    workers = WorkerProcesses(tmp_path / "workers")
    forever = {"iterations": 100000, "checkpoint_interval": 5, "eval_interval": 100000, "log_interval": 100000}
    try:
        with serve_process(settings, "--workers", "0", env=env, timeout=300) as url, \
                httpx.Client(base_url=url, timeout=120) as client:
            rig = loaded_rig(client, synth_folder)
            run = queue_runs(services, rig, [("no_aug", ["cam00", "cam01"])], spec=forever)[0]
            def trained() -> int:
                """The last iteration the run's worker reported (0 before any)."""
                return max((i for i, _ in services.runs.metrics(run, ["loss/total"]).get("loss/total", [])), default=0)

            for attempt in (1, 2):
                proc = workers.start(url)
                # Killed once this attempt trains past where the last one was killed, as an OOM kill would.
                before = trained()
                wait_for(lambda: services.runs.get(run).attempt == attempt and trained() > before, 240,
                         f"attempt {attempt} training", interval=0.2)
                assert services.runs.get(run).state == "running"
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                wait_for(lambda: services.runs.get(run).state != "running", 60, "the lease to lapse", interval=0.2)
            shown = client.get(f"/api/runs/{run}").json()
            assert (shown["state"], shown["attempt"], shown["lost_attempts"], shown["max_attempts"]) == (
                "failed", 2, 2, 2), workers.logs()
            assert shown["lease_owner"] is None
            from crossview.server.store.worker_runs import WorkerRunStore
            log = WorkerRunStore(services.db, services.blobs).claim_log(run)
            assert [(a, o) for _, a, _, o in log] == [(1, "lease lapsed"), (2, "lease lapsed")]
            assert shown["error"] == lost_error(2, 2, 2, log[-1][2], lapsed_at(shown["error"]))
    finally:
        workers.stop_all()
