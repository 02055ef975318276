"""A run's writes to the server, sent in order by a thread of their own.

The training thread hands over metric batches, recording chunks and checkpoints and goes on
training; it never waits on the server's answers, which on a loaded machine cost the loop more
than the 5 % a worker may add (benchmarks/service_workers.py measured 0.5-0.8 s of waiting in a
5 s run at a load average of 4 when the writes were made on the training thread).

One thread, one queue: the writes reach the server in the order they were handed over, so a
checkpoint is stored only after the metrics and recording up to it (a run resumed from it
replays only the iterations after it). The queue is bounded: when the server is slow or away
(a restart, retried with backoff), training waits once ``max_pending`` writes are pending
instead of piling them up. The first write that fails (a 409: cancelled or lease lost; the
server unreachable for good) stops the thread from writing anything more; ``failed`` tells the
loop to stop, and :meth:`drain` raises that error in the training thread.
"""
from __future__ import annotations

import queue
import threading
import time
from typing import Callable


class Uploads:
    def __init__(self, name: str, max_pending: int = 32):
        self._queue: queue.Queue = queue.Queue(maxsize=max_pending)
        self._error: BaseException | None = None
        self.waited = 0.0  # seconds the training thread spent waiting on writes (a full queue, drain)
        self._thread = threading.Thread(target=self._send, name=name, daemon=True)
        self._thread.start()

    @property
    def failed(self) -> bool:
        return self._error is not None

    def submit(self, write: Callable, *args) -> None:
        """Queue ``write(*args)``; blocks only while ``max_pending`` writes are pending."""
        started = time.perf_counter()
        self._queue.put((write, args))
        self.waited += time.perf_counter() - started

    def drain(self) -> None:
        """Wait until every queued write was sent; raise the error of the first that failed."""
        started = time.perf_counter()
        self._queue.join()
        self.waited += time.perf_counter() - started
        if self._error is not None:
            raise self._error

    def close(self) -> None:
        """Send what is queued, then end the thread (no error raised: see :meth:`drain`)."""
        self._queue.put(None)
        self._thread.join()

    def _send(self) -> None:
        while True:
            item = self._queue.get()
            try:
                if item is None:
                    return
                if self._error is None:  # after a failed write, nothing more is written
                    write, args = item
                    try:
                        write(*args)
                    except BaseException as exc:  # noqa: BLE001 - re-raised in the training thread by drain()
                        self._error = exc
            finally:
                self._queue.task_done()
