"""The library's training loop wired to one claimed run: the loop's callbacks, and the summary a
succeeded run posts as its result.

The loop knows nothing of HTTP (docs/architecture.md, "The pieces"): it calls hooks, and
``RunCallbacks`` wires them to the run's session, recording and upload thread, as ``crossview
train`` wires them to files (crossview/train/offline.py):

    on_metrics     buffered in the session; into the recording every 10th iteration and at each
                   evaluation; the buffered points and the recording's new bytes handed to the
                   upload thread when they are due
    on_record      the sampled views into the recording
    on_checkpoint  saved to the attempt's folder, then the metrics, the recording up to it and
                   the checkpoint handed to the upload thread, in that order
    should_stop    a stop flag (cancel, lost lease, SIGTERM) or a failed write

``run_summary`` holds the loop's final metrics and the attempt's timings: ``wall_seconds`` is the
span ``crossview train`` times, the rest is the worker's own (benchmarks/service_workers.py).
It goes out in the typed shape the server accepts (crossview/wire.py ``RunOutcome``), checked
here first: a non-finite float (a diverged loss) is sent as null, and a summary the server would
refuse fails the run here, with its reason, rather than as a 422 (docs/security/results.md).
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from crossview.wire import RunOutcome
from crossview.worker.session import RunSession
from crossview.worker.uploads import RecordingUpload, Uploads, upload_checkpoint

if TYPE_CHECKING:
    from crossview.wire import Claim

log = logging.getLogger("crossview.worker")


class RunCallbacks:
    """The loop's hooks for one attempt, while ``recorder`` is open and ``uploads`` runs.

    ``loop_state`` is what the loop last handed to ``on_checkpoint``: the very model, optimizer
    and random generators it trains with, not copies. So once the loop has stopped, it is the
    state after ``done_iteration``, which :meth:`checkpoint_after_stop` saves.
    """

    def __init__(self, session: RunSession, uploads: Uploads, recorder, recording: RecordingUpload,
                 checkpoint_path: Path, *, done_iteration: int = 0):
        self.session = session
        self.uploads = uploads
        self.recorder = recorder
        self.recording = recording
        self.checkpoint_path = checkpoint_path
        self.done_iteration = done_iteration  # the last iteration the loop reported (or resumed from)
        self.loop_state: dict = {}

    def hooks(self):
        """The ``crossview.train.loop.Callbacks`` to train with."""
        from crossview.train import loop

        return loop.Callbacks(on_metrics=self.on_metrics, on_record=self.on_record,
                              on_checkpoint=self.on_checkpoint, should_stop=self.should_stop)

    def on_metrics(self, iteration: int, values: dict) -> None:
        self.session.add_metrics(iteration, values)
        self.done_iteration = iteration
        if iteration % 10 == 0 or any(k.startswith("metric/") for k in values):
            self.recorder.log_scalars(iteration, values)
        now = time.monotonic()
        if self.session.metrics_due(now):
            self.session.queue_metrics(self.uploads.submit)
        if self.recording.due(now):
            self.recording.queue(self.uploads, self.recorder)

    def on_record(self, iteration: int, views: list[dict]) -> None:
        from crossview.recording import ViewLog

        self.recorder.log_views(iteration, [ViewLog(**v) for v in views])

    def on_checkpoint(self, iteration: int, state: dict) -> None:
        self.loop_state.update(state)
        self._save(state)
        # Metrics and recording first (the upload thread keeps the order): a run resumed from
        # this checkpoint replays only the iterations after it, so everything up to it must be
        # on the server.
        self.session.queue_metrics(self.uploads.submit)
        self.recording.queue(self.uploads, self.recorder)
        self.uploads.submit(upload_checkpoint, self.session, self.checkpoint_path, iteration,
                            self.checkpoint_path.read_bytes())
        log.info("run %s: checkpoint at iteration %s", self.session.claim.run, iteration)

    def should_stop(self) -> bool:
        return self.session.flags.any() or self.uploads.failed

    def checkpoint_after_stop(self) -> bool:
        """On SIGTERM, after the loop stopped: save the checkpoint the loop would have written
        after ``done_iteration`` (from ``loop_state``), unless its last one is that recent.
        Returns whether it saved one."""
        if not self.loop_state or self.done_iteration <= int(self.loop_state.get("iteration", 0)):
            return False
        self._save(self.loop_state, iteration=self.done_iteration)
        return True

    def _save(self, state: dict, **changes) -> None:
        from crossview.train.checkpoint import save_checkpoint

        run_id = {"run_id": self.session.claim.recording_id}
        save_checkpoint(self.checkpoint_path, **{**state, **changes, "extra": {**state.get("extra", {}), **run_id}})


@dataclass
class Timings:
    """One attempt's clock (``time.perf_counter``): fetching from ``fetch_started`` to ``started``;
    the span of ``crossview train``'s ``wall_seconds`` from ``started`` to ``trained`` (data,
    priors, the loop, its recording and checkpoints), and the upload thread's totals inside it."""

    fetch_started: float
    started: float
    trained: float = 0.0
    server_write_seconds: float = 0.0  # the writes' time on the upload thread
    upload_wait_seconds: float = 0.0   # the training thread's wait on them (a full queue)


def rank_suggestions(checkpoint_path: Path, spec) -> list[dict] | None:
    """The views to label next (crossview/suggest.py), as many as a result keeps, from the final
    checkpoint: the server never loads a model, so the worker ranks them where the model is
    (docs/suggest.md "Where it runs"). None when there is no checkpoint, or when ranking fails
    (logged): a run's result never fails for its suggestions."""
    from crossview.suggest import MAX_COUNT, suggest_views
    from crossview.train.checkpoint import load_checkpoint
    from crossview.train.spec import resolve_device

    if not checkpoint_path.is_file():
        return None
    try:
        chosen = suggest_views(load_checkpoint(checkpoint_path), spec.rig, count=MAX_COUNT,
                               device=str(resolve_device(spec)))
    except Exception:  # noqa: BLE001  (the run succeeded; only its suggestions are lost, and said so)
        log.exception("run: ranking the views to label next failed; the result goes without suggestions")
        return None
    return [s.as_dict() for s in chosen]


def run_summary(claim: Claim, spec, result, times: Timings, predictions: str | None,
                suggestions: list[dict] | None = None) -> dict:
    """The ``result`` of a succeeded run; ``predictions`` is the sha256 of its masks' zip,
    ``suggestions`` the views to label next (rank_suggestions)."""
    summary = {
        "run_id": claim.run, "method": spec.method, "labeled_cameras": spec.labeled_cameras,
        "iterations": result.iterations_done, "cancelled": result.cancelled,
        "metrics": result.metrics.get("overall", {}), "per_camera": result.metrics.get("per_camera", {}),
        "seconds_per_iteration": result.seconds_per_iteration,
        "transfer_forward_share": result.transfer_forward_share,
        "wall_seconds": times.trained - times.started,
        "final_losses": result.losses[-1] if result.losses else {},
        "attempt": claim.attempt,
        # Before and after the span of wall_seconds: the manifest, blobs and checkpoint from
        # the server; the last recording bytes, metrics and the predictions to it.
        "fetch_seconds": times.started - times.fetch_started,
        "finish_seconds": time.perf_counter() - times.trained,
        # During wall_seconds: how long the writes took on the upload thread, and how long
        # the training thread waited on them (a full queue); the wait for the last ones
        # after it is in finish_seconds.
        "server_write_seconds": times.server_write_seconds,
        "upload_wait_seconds": times.upload_wait_seconds,
    }
    if predictions is not None:
        summary["predictions_sha256"] = predictions
    if suggestions is not None:
        summary["suggestions"] = suggestions
    return RunOutcome.model_validate(_finite(summary)).stored()


def _finite(value):
    """JSON has no NaN or infinity, and the server refuses them: they go out as null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value
