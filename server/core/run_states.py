"""A run's life in one place: its states, the moves between them, which states are final, and the
lease rule (who may write to a running run). Everything else derives from here: the ``runs.state``
CHECK constraint (server/store/models.py), the API's state enum and ``GET /api/runs/states``
(server/api/schemas/runs.py), the store's conditional updates (server/store/runs.py, ``move_run``)
and, through that endpoint, the web pages (web/static/js/states.js).

              claim                 succeed
    queued -----------> running -------------> succeeded
     |  ^  <-----------   |  |      fail, abandon
     |  |    requeue,     |  +-----------------> failed ----+
     |  |    release      | cancel                          |
     |  |                 v                                 |
     +--|-- cancel --> cancelled                            |
        |                 |                                 |
        +---- retry ------+---------------------------------+

A lapsed lease (the worker was killed, lost its machine, or stopped renewing) is a lost attempt:
the sweeper requeues the run, or, once ``max_attempts`` attempts were lost since it was queued or
retried, abandons it (failed, with :func:`lost_error` as its error) instead of requeueing it
forever (issue 20, point 8). A release (a worker stopping on SIGTERM) is no loss.

Adding a state is one edit here (a member of RunState, the moves that enter and leave it) plus an
Alembic migration that rewrites the ``ck_runs_state`` constraint; tests/server/test_run_states.py
checks that every place follows.
"""
from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timezone
from enum import StrEnum

from crossview.server.core.domain import Conflict


class RunState(StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"


STATES: tuple[str, ...] = tuple(s.value for s in RunState)
INITIAL = RunState.QUEUED  # a new run waits here for a worker
LEASED = RunState.RUNNING  # the one state in which a worker holds the run (the lease rule below)
FINAL: tuple[str, ...] = (RunState.SUCCEEDED.value, RunState.FAILED.value, RunState.CANCELLED.value)


@dataclass(frozen=True)
class Transition:
    """A named move ``sources -> target``. ``lease``: only the worker holding the run's current
    attempt may make it; ``outcome``: what the claim log records as the end of that attempt (None:
    the move ends none); ``verb``: how a refusal names the move."""

    name: str
    sources: tuple[RunState, ...]
    target: RunState
    by: str  # who makes it: "worker", "user" or "server" (the lease sweeper)
    verb: str
    lease: bool = False
    outcome: str | None = None

    @property
    def from_states(self) -> list[str]:
        """The sources as plain strings, as a query binds them."""
        return [state.value for state in self.sources]

    def refusal(self, run_id: int, state: str, attempt: int, lease_owner: int | None,
                worker: int | None = None, worker_attempt: int | None = None) -> str | None:
        """Why this move may not be made on a run that is ``state`` at ``attempt`` held by
        ``lease_owner`` (for a leased move, by ``worker`` as ``worker_attempt``); None: it may."""
        if self.lease:
            return lease_refusal(run_id, state, attempt, lease_owner, worker, worker_attempt)
        if state not in self.sources:
            return f"run {run_id} is {state}; only a {' or '.join(self.sources)} run can be {self.verb}"
        return None


Q, R, S, F, C = (RunState.QUEUED, RunState.RUNNING, RunState.SUCCEEDED, RunState.FAILED, RunState.CANCELLED)
TRANSITIONS: dict[str, Transition] = {t.name: t for t in (
    Transition("claim", (Q,), R, by="worker", verb="claimed"),
    Transition("succeed", (R,), S, by="worker", verb="finished", lease=True, outcome="succeeded"),
    Transition("fail", (R,), F, by="worker", verb="finished", lease=True, outcome="failed"),
    Transition("release", (R,), Q, by="worker", verb="released", lease=True, outcome="released"),
    Transition("requeue", (R,), Q, by="server", verb="requeued", outcome="lease lapsed"),
    Transition("abandon", (R,), F, by="server", verb="abandoned", outcome="lease lapsed"),
    Transition("cancel", (Q, R), C, by="user", verb="cancelled", outcome="cancelled"),
    Transition("retry", (F, C), Q, by="user", verb="retried"),
)}
del Q, R, S, F, C

# Not a move: the guard of every write a worker makes to the run it holds (heartbeat, metrics,
# recording chunks, checkpoints, log, predictions). The state stays; the lease rule decides.
HOLD = Transition("hold", (LEASED,), LEASED, by="worker", verb="written to", lease=True)

# The moves by which a worker ends its attempt, by the state its result names.
WORKER_ENDS: dict[str, Transition] = {t.target.value: t for t in TRANSITIONS.values()
                                      if t.lease and t.target.value in FINAL}


def lost_error(lost: int, max_attempts: int, attempt: int, worker: int | None, lapsed_at: datetime) -> str:
    """The error of a run abandoned after its ``lost``-th lost attempt (a lease that lapsed)."""
    at = lapsed_at.astimezone(timezone.utc).isoformat(timespec="seconds")
    return (f"the run's worker was lost {lost} times (max_attempts {max_attempts}): the lease of attempt "
            f"{attempt} (worker {worker}) lapsed at {at}; retry the run to try again")


def lease_refusal(run_id: int, state: str, attempt: int, lease_owner: int | None, worker: int | None,
                  worker_attempt: int | None) -> str | None:
    """The lease rule: only the worker that holds a running run's current attempt writes to it.
    Returns why ``worker`` writing as ``worker_attempt`` is refused (None: it may write)."""
    if state == LEASED and lease_owner == worker and attempt == worker_attempt:
        return None
    if state == RunState.CANCELLED:
        return f"run {run_id} was cancelled"
    if state in FINAL:
        return f"run {run_id} is already {state}"
    if state == RunState.QUEUED:
        return f"run {run_id}: the lease of attempt {worker_attempt} lapsed and the run went back to the queue"
    return (f"run {run_id}: lease taken over: attempt {attempt} is held by worker {lease_owner}; "
            f"worker {worker} holds attempt {worker_attempt} no longer")


class Refused(Conflict):
    """A move or write the run's state (or its lease) does not allow; ``detail`` says why, and the
    run's ``state`` and ``attempt`` are those the refusal was decided on."""

    def __init__(self, detail: str, state: str, attempt: int):
        super().__init__(detail)
        self.state = state
        self.attempt = attempt
