"""One run's HTTP session: the writes a worker makes to the server about the run it holds.

Every write names the lease (worker, attempt) and goes to ``/api/worker/runs/{run}/...``:

    metrics      buffered here, sent in batches (idempotent by run, name, iteration) with the
                 log tail: every ``metric_seconds`` while training, before each checkpoint and
                 at the end
    log          the last ``LOG_LINES`` lines logged while the run goes (the tail the server shows)
    heartbeat    the lease renewed (worker/heartbeat.py runs it on a thread)
    result       succeeded with the run's summary, or failed with the traceback's tail
    release      the lease given back (SIGTERM, or stopped before the first iteration)

A 409 on any write means a cancel (which the heartbeat reply confirms) or a lost lease: it sets
the stop flag and is raised again. The recording, checkpoints and predictions go through the
same ``write`` (worker/uploads.py); while training, the writes run on the upload thread.
"""
from __future__ import annotations

import collections
import logging
import time
from typing import TYPE_CHECKING, Callable

from crossview.worker.client import LeaseLost, ServerClient, ServerUnreachable
from crossview.worker.heartbeat import StopFlags

if TYPE_CHECKING:
    from crossview.wire import Claim

METRIC_BATCH = 1000
LOG_LINES = 200


class RunLog(logging.Handler):
    """The last LOG_LINES lines logged while this run goes (the log tail the server shows)."""

    def __init__(self):
        super().__init__(logging.INFO)
        self.lines: collections.deque[str] = collections.deque(maxlen=LOG_LINES)
        self.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(self.format(record))

    def text(self) -> str:
        return "\n".join(self.lines) + "\n"


class RunSession:
    def __init__(self, client: ServerClient, claim: Claim, worker_id: int, flags: StopFlags, *,
                 metric_seconds: float = 2.0):
        self.client = client
        self.claim = claim
        self.flags = flags
        self.metric_seconds = metric_seconds
        self.lease = {"worker": worker_id, "attempt": claim.attempt}
        self.log = RunLog()
        self.write_seconds = 0.0  # spent waiting on the server's answers to this run's writes
        self._points: list[dict] = []
        self._last_metrics_sent = time.monotonic()

    def path(self, what: str) -> str:
        return f"/api/worker/runs/{self.claim.run}/{what}"

    def write(self, method: str, what: str, **kwargs):
        """A write under the lease. A 409 is either a cancel (which the heartbeat reply confirms)
        or a lost lease; either way the run stops and the error is re-raised."""
        started = time.perf_counter()
        try:
            return self.client.json(method, self.path(what), **kwargs)
        except LeaseLost as exc:
            if not self._confirm_cancelled():
                self.flags.lose(self.claim.run, str(exc.detail))
            raise
        finally:
            self.write_seconds += time.perf_counter() - started

    def heartbeat(self, client: ServerClient | None = None) -> dict:
        """Renew the lease (on ``client``: the heartbeat thread's own); the reply's ``state``
        says ``cancelled`` when a user cancelled the run."""
        return (client or self.client).json("POST", self.path("heartbeat"), json=self.lease)

    def _confirm_cancelled(self) -> bool:
        if self.flags.cancelled.is_set():
            return True
        try:
            reply = self.heartbeat()
        except (LeaseLost, ServerUnreachable):
            return False
        if reply["state"] == "cancelled":
            self.flags.cancel(self.claim.run)
            return True
        return False

    # ------------------------------------------------------------------ metrics and the log tail
    def add_metrics(self, iteration: int, values: dict) -> None:
        self._points += [{"name": k, "iteration": iteration, "value": float(v)} for k, v in values.items()]

    def metrics_due(self, now: float) -> bool:
        """Whether the buffered points should go now: ``metric_seconds`` passed, or a full batch."""
        return now - self._last_metrics_sent >= self.metric_seconds or len(self._points) >= METRIC_BATCH

    def send_metrics(self) -> None:
        """The buffered points and the log tail, now (outside training; inside it, see queue_metrics)."""
        points, self._points = self._points, []
        self._send_points(points, self.log.text())
        self._last_metrics_sent = time.monotonic()

    def queue_metrics(self, submit: Callable) -> None:
        """The same, handed to ``submit``: the run's upload thread's (worker/uploads.py), while
        training; training goes on."""
        points, self._points = self._points, []
        submit(self._send_points, points, self.log.text())
        self._last_metrics_sent = time.monotonic()

    def _send_points(self, points: list[dict], log_text: str) -> None:
        for start in range(0, len(points), METRIC_BATCH):
            self.write("POST", "metrics", json={**self.lease, "points": points[start:start + METRIC_BATCH]})
        self.write("PUT", "log", json={**self.lease, "text": log_text})

    # ------------------------------------------------------------------ the lease's end
    def result(self, state: str, **body) -> None:
        """``succeeded`` with ``result=`` the run's summary, or ``failed`` with ``error=`` its traceback."""
        self.write("POST", "result", json={**self.lease, "state": state, **body})

    def release(self) -> None:
        """Give the lease back: the run goes back to the queue (and resumes from its last checkpoint)."""
        self.write("POST", "release", json=self.lease)
