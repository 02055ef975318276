"""The lease sweeper: a thread of the server that puts runs whose lease lapsed (their worker
was killed, its machine lost, or it stopped renewing) back in the queue, every
``lease_sweep_seconds``. The next claim resumes such a run from its last checkpoint."""
from __future__ import annotations

import logging
import threading

from server.store.runs import RunStore

log = logging.getLogger("crossview.sweeper")


class LeaseSweeper:
    def __init__(self, runs: RunStore, interval_seconds: float):
        self.runs = runs
        self.interval = interval_seconds
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="lease-sweeper", daemon=True)

    def start(self) -> "LeaseSweeper":
        self._thread.start()
        return self

    def sweep(self) -> list[int]:
        requeued = self.runs.requeue_lapsed()
        if requeued:
            log.warning("lease lapsed, requeued: runs %s", ", ".join(map(str, requeued)))
        return requeued

    def _loop(self) -> None:
        while not self._stop.wait(self.interval):
            try:
                self.sweep()
            except Exception:  # noqa: BLE001 - a failed sweep (database restarting) is retried next time
                log.exception("lease sweep failed")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
