"""The worker's main loop: register, then claim the oldest queued run, train it, repeat.

SIGTERM (or SIGINT) asks it to stop: an idle worker exits at once, one in its warm-up (no lease
held yet) too, the warm-up interrupted; a busy one stops its run
between two iterations, checkpoints it, sends what it has and releases the lease, so the run
goes back to the queue and the next worker resumes it (worker/job.py).
"""
from __future__ import annotations

import logging
import signal
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from crossview.wire import Claim
from crossview.worker.cache import BlobCache
from crossview.worker.client import ApiError, ServerClient, ServerUnreachable
from crossview.worker.job import RunJob
from crossview.worker.live import LiveProxy

log = logging.getLogger("crossview.worker")


class WarmUpStopped(BaseException):
    """Raised by the signal handler in the warm-up (a BaseException: the warm-up's own errors are
    caught as Exception); its temporary folder is removed on the way out."""


@dataclass
class WorkerOptions:
    server: str
    token: str | None
    name: str
    cache_dir: Path
    device: str = "cpu"                  # resolved (worker/device.py): what runs of spec device auto train on
    poll_seconds: float = 0.5           # an idle worker claims this often: a queued run starts within it
    upload_seconds: float = 3.0
    metric_seconds: float = 2.0
    max_runs: int | None = None          # exit after this many runs (tests, batch schedulers)
    exit_when_idle: float | None = None  # exit after the queue stayed empty this long
    give_up_after: float = 3600.0        # seconds the server may stay unreachable
    warm_up: bool = True                 # a tiny run of its own before the first claim (worker/warmup.py)
    weights_dirs: tuple[Path, ...] = ()  # resolved folders a spec's init / backbone_weights may name (none: no file)


class Worker:
    def __init__(self, options: WorkerOptions):
        self.options = options
        self.shutdown = threading.Event()
        self.client = ServerClient(options.server, options.token, give_up_after=options.give_up_after,
                                   stopping=self.shutdown.is_set)
        self.cache = BlobCache(options.cache_dir)
        self.live = LiveProxy()  # shared by the runs: an unreachable proxy is warned about once
        self.id: int | None = None
        self.outcomes: list[tuple[int, str]] = []
        self._warming = False  # in the warm-up: SIGTERM interrupts it (it holds no lease, sends nothing)

    def install_signal_handlers(self) -> None:
        def stop(signum, _frame):
            log.info("worker %s: %s: stopping after the current iteration", self.id, signal.Signals(signum).name)
            self.shutdown.set()
            if self._warming:  # nothing held yet: the warm-up ends here, as Ctrl-C would end it
                raise WarmUpStopped

        signal.signal(signal.SIGTERM, stop)
        signal.signal(signal.SIGINT, stop)

    def close(self) -> None:
        """Close the server connections (after :meth:`run_forever`; the parent watch ends too)."""
        self.shutdown.set()
        self.client.close()

    def stop_with_parent(self, parent_pid: int, every: float = 1.0) -> None:
        """Stop as on SIGTERM once ``parent_pid`` is gone (the server that started this worker died)."""
        import os

        def watch():
            while not self.shutdown.wait(every):
                if os.getppid() != parent_pid:
                    log.warning("worker %s: parent process %s is gone: stopping", self.id, parent_pid)
                    self.shutdown.set()

        threading.Thread(target=watch, name="parent-watch", daemon=True).start()

    def register(self) -> int:
        import torch

        from crossview.worker.device import describe

        device = describe(self.options.device)
        reply = self.client.json("POST", "/api/worker/register", json={
            "name": self.options.name, "host": socket.gethostname(), "device": device,
            "torch_version": torch.__version__})
        self.id = reply["id"]
        log.info("worker %s registered as %r at %s, training on %s", self.id, self.options.name, self.options.server,
                 device)
        return self.id

    def warm_up(self) -> None:
        """Pay the process's one-off costs before holding any lease (worker/warmup.py)."""
        from crossview.worker.warmup import warm_up

        log.info("worker %s: warming up before the first claim (--no-warm-up skips it)", self.id)
        try:
            try:
                self._warming = True
                # A SIGTERM between the line above and the flag only set the shutdown event.
                if self.shutdown.is_set():
                    raise WarmUpStopped
                warm_up()
            finally:
                self._warming = False
        except WarmUpStopped:
            log.info("worker %s: warm-up stopped (SIGTERM before any claim)", self.id)
        except Exception as exc:  # noqa: BLE001 - a failed warm-up costs only its purpose
            log.warning("worker %s: warm-up failed (%s: %s); the first run pays its one-off costs",
                        self.id, type(exc).__name__, exc)

    def claim(self) -> Claim | None:
        reply = self.client.json("POST", "/api/worker/claim", json={"worker": self.id})
        return None if reply is None else Claim.model_validate(reply)

    def run_forever(self) -> int:
        """Claim and train until told to stop; returns the process exit status."""
        try:
            self.register()
        except ServerUnreachable as exc:
            log.error("worker: cannot reach the server: %s", exc)
            return 1
        except ApiError as exc:
            log.error("worker: the server refused to register this worker: %s", exc)
            return 2
        if self.options.warm_up and not self.shutdown.is_set():
            self.warm_up()
        idle_since = time.monotonic()
        while not self.shutdown.is_set():
            if self.options.max_runs is not None and len(self.outcomes) >= self.options.max_runs:
                log.info("worker %s: %s runs done (--max-runs): stopping", self.id, len(self.outcomes))
                break
            try:
                claim = self.claim()
            except ServerUnreachable as exc:
                if self.shutdown.is_set():
                    break
                log.error("worker %s: server unreachable: %s", self.id, exc)
                return 1
            if claim is None:
                idle_exit = self.options.exit_when_idle
                if idle_exit is not None and time.monotonic() - idle_since >= idle_exit:
                    log.info("worker %s: the queue stayed empty for %g s: stopping", self.id, idle_exit)
                    break
                self.shutdown.wait(self.options.poll_seconds)
                continue
            job = RunJob(self.client, self.cache, self.options.cache_dir / "work", self.id, claim, self.shutdown,
                         upload_seconds=self.options.upload_seconds, metric_seconds=self.options.metric_seconds,
                         live=self.live, device=self.options.device, weights_dirs=self.options.weights_dirs)
            outcome = job.run()
            self.outcomes.append((claim.run, outcome))
            log.info("worker %s: run %s %s", self.id, claim.run, outcome)
            idle_since = time.monotonic()
        log.info("worker %s: stopped", self.id)
        return 0
