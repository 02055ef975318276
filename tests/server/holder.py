"""A worker holding a run, writing what its endpoints write through the worker store (for the
tests that need a run's files or metric points without a worker process)."""
from __future__ import annotations

from crossview.server.store.worker_runs import WorkerRunStore


class Holder:
    """A worker holding the oldest queued run, writing through the worker store as its endpoints do."""

    def __init__(self, services, name: str = "w"):
        self.services = services
        self.store = WorkerRunStore(services.db, services.blobs)
        self.worker = services.runs.register_worker(name)
        self.claim()

    def claim(self):
        claimed = self.services.runs.claim(self.worker, lease_seconds=60)
        self.run, self.attempt = claimed.id, claimed.attempt
        return self

    def lapse_and_reclaim(self):
        """The lease lapses (the worker was killed); the run is claimed again, as attempt n+1."""
        from datetime import timedelta

        from crossview.server.store.models import utcnow

        assert self.services.runs.requeue_lapsed(now=utcnow() + timedelta(seconds=61)) == [self.run]
        return self.claim()

    def metrics(self, points):
        return self.store.add_metrics(self.run, self.worker, self.attempt, points)

    def chunk(self, offset: int, data: bytes):
        return self.store.add_chunk(self.run, self.worker, self.attempt, self.attempt, offset, data)

    def checkpoint(self, iteration: int, data: bytes):
        return self.store.add_checkpoint(self.run, self.worker, self.attempt, iteration, data)

    def log(self, text: str):
        return self.store.set_log_tail(self.run, self.worker, self.attempt, text)
