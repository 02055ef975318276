"""Every place that knows a run's states follows server/core/run_states.py, on SQLite and Postgres.

Adding a state is one edit in server/core/run_states.py (a member of RunState and the moves that
enter and leave it) plus its Alembic migration in migrations/versions/ rewriting ``ck_runs_state``;
these tests then say what else is missing: the migrated database's CHECK constraint, the OpenAPI
enum, ``GET /api/runs/states``, the store's moves (a new move needs its store method in MOVES
below), the web pages (which may not spell a state).
"""
from __future__ import annotations

import re
from datetime import timedelta
from pathlib import Path

import pytest
from sqlalchemy import text, update
from sqlalchemy.exc import IntegrityError

from crossview.server.core.domain import Conflict
from crossview.server.core.run_states import FINAL, INITIAL, LEASED, STATES, TRANSITIONS, WORKER_ENDS, RunState
from crossview.server.store.models import Run, utcnow
from crossview.server.store.runs import NewRun
from crossview.server.store.worker_runs import WorkerRunStore

REPO = Path(__file__).resolve().parents[2]


def runs_maker(services):
    """A function that queues one more run on one rig."""
    rig = services.rigs.create("dome")
    manifest = services.rigs.manifest(rig.id)
    return lambda: services.runs.create([NewRun(rig.id, manifest.id, manifest.hash, {}, "no_aug", ["cam00"])])[0].id


def put(services, run_id: int, state: str, worker: int | None = None) -> None:
    """Set the run's state as it is (attempt 1; held by ``worker`` while running), bypassing the moves."""
    held = state == LEASED
    with services.db.write() as s:
        s.execute(update(Run).where(Run.id == run_id).values(
            state=str(state), attempt=1, lease_owner=worker if held else None,
            lease_expires_at=utcnow() + timedelta(seconds=60) if held else None))


def constraint_states(services) -> list[str]:
    """The states the migrated database's ck_runs_state allows, read from its catalog."""
    with services.db.read() as s:
        if s.get_bind().dialect.name == "postgresql":
            definition = s.scalar(text("SELECT pg_get_constraintdef(oid) FROM pg_constraint "
                                       "WHERE conname = 'ck_runs_state'"))
        else:
            table = s.scalar(text("SELECT sql FROM sqlite_master WHERE type = 'table' AND name = 'runs'"))
            definition = re.search(r"CONSTRAINT ck_runs_state CHECK \(([^)]*)\)", table).group(1)
    return re.findall(r"'([^']+)'", definition)


def test_final_states_are_left_only_by_a_user_s_move_and_workers_end_in_them():
    for state in STATES:
        leaving = {t.by for t in TRANSITIONS.values() if state in t.sources}
        assert (state in FINAL) == (leaving <= {"user"}), state
    assert set(WORKER_ENDS) <= set(FINAL) and all(t.lease for t in WORKER_ENDS.values())
    assert INITIAL in STATES and LEASED in STATES


def test_the_migration_head_s_constraint_takes_every_state_and_refuses_others(services):
    assert constraint_states(services) == list(STATES)
    assert max(map(len, STATES)) <= Run.__table__.c.state.type.length
    run_id = runs_maker(services)()
    for state in STATES:
        put(services, run_id, state)
        assert services.runs.get(run_id).state == state
    with pytest.raises(IntegrityError, match="ck_runs_state"):
        put(services, run_id, "sleeping")


def test_the_api_s_enum_and_the_states_endpoint_are_the_module_s(api):
    schemas = api.get("/openapi.json").json()["components"]["schemas"]
    for model in ("RunSummaryRead", "RunListedRead", "RunRead", "ResultCell"):
        assert schemas[model]["properties"]["state"]["enum"] == list(STATES), model
    assert schemas["RunStatesRead"]["properties"]["final"]["items"]["enum"] == list(STATES)
    listing = api.get("/openapi.json").json()["paths"]["/api/runs"]["get"]["parameters"]
    state = next(p for p in listing if p["name"] == "state")["schema"]["anyOf"][0]
    assert state["enum"] == list(STATES)
    assert api.get("/api/runs/states").json() == {
        "states": list(STATES), "initial": INITIAL, "leased": LEASED, "final": list(FINAL),
        "transitions": [{"name": t.name, "sources": t.from_states, "target": t.target, "by": t.by, "lease": t.lease}
                        for t in TRANSITIONS.values()]}


# How the store makes each move: a call that answers the moved run's id, or None when nothing moved
# (claim, requeue and abandon answer nothing rather than raising: no run to claim, no lease lapsed).
def _claim(services, run_id, worker):
    run = services.runs.claim(worker, lease_seconds=60)
    return run and run.id


def _requeue(services, run_id, worker):
    return next(iter(services.runs.requeue_lapsed(now=utcnow() + timedelta(hours=1))), None)


def _abandon(services, run_id, worker):
    """The sweep at a run's last allowed lost attempt (max_attempts 1: its first)."""
    return next(iter(services.runs.sweep_lapsed(now=utcnow() + timedelta(hours=1), max_attempts=1).abandoned), None)


def _finish(state):
    return lambda services, run_id, worker: services.runs.finish(run_id, worker, 1, state.value).id


MOVES = {
    "claim": _claim,
    "succeed": _finish(RunState.SUCCEEDED),
    "fail": _finish(RunState.FAILED),
    "release": lambda services, run_id, worker: WorkerRunStore(services.db, services.blobs).release(
        run_id, worker, 1) and run_id,
    "requeue": _requeue,
    "abandon": _abandon,
    "cancel": lambda services, run_id, worker: services.runs.cancel(run_id).id,
    "retry": lambda services, run_id, worker: services.runs.retry(run_id).id,
}


def test_the_store_makes_each_move_from_its_sources_once_and_refuses_it_elsewhere_with_its_reason(services):
    assert set(MOVES) == set(TRANSITIONS), "a new move needs its store method, and its entry in MOVES"
    new_run = runs_maker(services)
    worker = services.runs.register_worker("w")
    for name, move in TRANSITIONS.items():
        for state in STATES:
            run_id, where = new_run(), f"{name} from {state}"
            put(services, run_id, state, worker)
            if state in move.sources:
                assert MOVES[name](services, run_id, worker) == run_id, where
                assert services.runs.get(run_id).state == move.target, where
            # Refused where it does not start from (and a second time: it does not start from where it led).
            before = services.runs.get(run_id)
            why = move.refusal(run_id, before.state, before.attempt, before.lease_owner, worker, 1)
            assert why is not None and before.state not in move.sources, where
            if name in ("claim", "requeue", "abandon"):
                assert MOVES[name](services, run_id, worker) is None, where
            else:
                with pytest.raises(Conflict) as refused:
                    MOVES[name](services, run_id, worker)
                assert refused.value.detail == why, where
            assert services.runs.get(run_id) == before, where
            put(services, run_id, RunState.CANCELLED)  # out of the queue and the sweep of the next pair


def test_the_web_pages_never_spell_a_run_state():
    # The check's own states (rig.js) and an upload row's "failed" class are not a run's.
    allowed = {("pages/rig.js", "queued"), ("pages/rig.js", "running"), ("pages/rig.js", "failed"),
               ("upload.js", "failed")}
    root = REPO / "web" / "static" / "js"
    spelled = {(str(path.relative_to(root)), state) for path in root.rglob("*.js") for state in STATES
               if re.search(rf"""["'`]{state}["'`]""", path.read_text())}
    assert spelled <= allowed, sorted(spelled - allowed)
