"""The lease of one run kept alive, and why the run should stop.

A thread renews the lease every ``heartbeat_seconds`` (a third of the lease) on a client of its
own, so a training thread busy for a while never lets the lease lapse. The reply says
``cancelled`` when a user cancelled the run; a 409 means the lease was lost. Either sets a stop
flag, as SIGTERM does (the worker's ``shutdown``): the loop asks ``StopFlags.any`` before each
iteration, so any of them stops the run between two iterations.
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from typing import Callable

from crossview.worker.client import LeaseLost, ServerClient, ServerUnreachable

log = logging.getLogger("crossview.worker")


@dataclass
class StopFlags:
    """Why the run should stop; set by the heartbeat thread, a refused write and the signal handler."""

    cancelled: threading.Event = field(default_factory=threading.Event)
    lost: threading.Event = field(default_factory=threading.Event)
    shutdown: threading.Event = field(default_factory=threading.Event)
    lost_reason: str = ""

    def any(self) -> bool:
        return self.cancelled.is_set() or self.lost.is_set() or self.shutdown.is_set()

    def cancel(self, run: int) -> None:
        if not self.cancelled.is_set():
            log.info("run %s: cancelled by the server", run)
            self.cancelled.set()

    def lose(self, run: int, reason: str) -> None:
        if not self.lost.is_set():
            self.lost_reason = reason
            self.lost.set()
            log.warning("run %s: giving the run up: %s", run, reason)


class Heartbeat:
    """The thread that renews the lease of ``run`` every ``every`` seconds until :meth:`stop`.
    ``beat(client)`` posts one heartbeat (worker/session.py ``RunSession.heartbeat``); the thread
    posts on a clone of ``client``, its own."""

    def __init__(self, beat: Callable[[ServerClient], dict], client: ServerClient, flags: StopFlags, run: int,
                 every: float):
        self.beat = beat
        self.client = client
        self.flags = flags
        self.run = run
        self.every = every
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._beat, name=f"heartbeat-{self.run}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """No heartbeat after this returns (the result or release ends the lease: one would be refused)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=self.every + 65)

    def _beat(self) -> None:
        client = self.client.clone()  # its own connections: the training thread uses the other client
        try:
            self._beat_until_stopped(client)
        finally:
            client.close()

    def _beat_until_stopped(self, client: ServerClient) -> None:
        while not self._stop.wait(self.every):
            try:
                reply = self.beat(client)
            except LeaseLost as exc:
                if not self._stop.is_set():
                    self.flags.lose(self.run, str(exc.detail))
                return
            except ServerUnreachable as exc:
                log.warning("run %s: heartbeat: %s", self.run, exc)
                continue
            if reply["state"] == "cancelled":
                self.flags.cancel(self.run)
