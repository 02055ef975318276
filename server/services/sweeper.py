"""The server's sweepers, each a thread that does one pass every so often:

- the lease sweeper puts runs whose lease lapsed (their worker was killed, its machine lost, or
  it stopped renewing) back in the queue, every ``lease_sweep_seconds``; the next claim resumes
  such a run from its last checkpoint; a run that lost ``max_attempts`` attempts so is failed
  instead (server/core/run_states.py, ``abandon``);
- the blob sweeper collects the blob files no committed row names (server/store/blob_gc.py), at
  start and every ``blob_gc_seconds``.
"""
from __future__ import annotations

import logging
import threading

from crossview.server.store.blob_gc import BlobCollector
from crossview.server.core.settings import DEFAULT_MAX_ATTEMPTS
from crossview.server.store.runs import Lapsed, RunStore

log = logging.getLogger("crossview.sweeper")


class Periodic:
    """Calls :meth:`sweep` every ``interval_seconds`` in a daemon thread (first at once with
    ``at_start``); a pass that fails (the database restarting) is logged and tried next time."""

    what = "sweep"

    def __init__(self, interval_seconds: float, *, at_start: bool = False):
        self.interval = interval_seconds
        self.at_start = at_start
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=self.what.replace(" ", "-"), daemon=True)

    def start(self) -> "Periodic":
        self._thread.start()
        return self

    def sweep(self):
        raise NotImplementedError

    def _pass(self) -> None:
        try:
            self.sweep()
        except Exception:  # noqa: BLE001 - retried next time
            log.exception("%s failed", self.what)

    def _loop(self) -> None:
        if self.at_start:
            self._pass()
        while not self._stop.wait(self.interval):
            self._pass()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)


class LeaseSweeper(Periodic):
    what = "lease sweep"

    def __init__(self, runs: RunStore, interval_seconds: float, max_attempts: int = DEFAULT_MAX_ATTEMPTS):
        super().__init__(interval_seconds)
        self.runs = runs
        self.max_attempts = max_attempts

    def sweep(self) -> Lapsed:
        lapsed = self.runs.sweep_lapsed(max_attempts=self.max_attempts)
        if lapsed.requeued:
            log.warning("lease lapsed, requeued: runs %s", ", ".join(map(str, lapsed.requeued)))
        if lapsed.abandoned:
            log.warning("lease lapsed %d times (max_attempts), failed: runs %s", self.max_attempts,
                        ", ".join(map(str, lapsed.abandoned)))
        return lapsed


class BlobSweeper(Periodic):
    what = "blob collection"

    def __init__(self, collector: BlobCollector, interval_seconds: float):
        super().__init__(interval_seconds, at_start=True)
        self.collector = collector

    def sweep(self):
        return self.collector.collect()
