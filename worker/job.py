"""One claimed run, start to end: fetch its data, train it with the library's loop, and end the
lease with a result or a release (docs/architecture.md, "Runs"). The pieces it puts together:

    worker/session.py    the run's writes to the server under its lease (metrics, log tail,
                         result, release); a 409 on any write means the lease was lost
    worker/heartbeat.py  the lease renewed every ``heartbeat_seconds`` on a thread; the stop
                         flags (cancel seen in its reply, lost lease, SIGTERM)
    worker/uploads.py    the upload thread; the recording in chunks at an offset (at least every
                         ``upload_seconds`` and at the end), checkpoints, the predictions zip
    worker/training.py   the loop's callbacks wired to the three above; the result's summary

The loop asks ``should_stop`` before each iteration, so a cancel, a lost lease or SIGTERM stops
it between iterations. How the run ended is what :meth:`RunJob.run` returns: succeeded (the
result sent), failed (the traceback's tail sent), cancelled, lost, or released (SIGTERM: the
last iteration checkpointed and sent, the run back in the queue to resume from it).
"""
from __future__ import annotations

import logging
import threading
import time
import traceback
from pathlib import Path

from crossview.wire import Claim
from crossview.worker.cache import BlobCache
from crossview.worker.client import ApiError, LeaseLost, ServerClient, ServerUnreachable
from crossview.worker.heartbeat import Heartbeat, StopFlags
from crossview.worker.live import LiveProxy
from crossview.worker.session import RunSession
from crossview.worker.spec_files import checked_spec
from crossview.worker.training import RunCallbacks, Timings, rank_suggestions, run_summary
from crossview.worker.uploads import RecordingUpload, Uploads, upload_checkpoint, upload_predictions

log = logging.getLogger("crossview.worker")


class RunJob:
    def __init__(self, client: ServerClient, cache: BlobCache, work_dir: Path, worker_id: int, claim: Claim,
                 shutdown: threading.Event, *, upload_seconds: float = 3.0, metric_seconds: float = 2.0,
                 live: LiveProxy | None = None, device: str = "auto", weights_dirs: tuple[Path, ...] = ()):
        self.client = client
        self.weights_dirs = weights_dirs  # resolved (worker/spec_files.py): where a spec's files may be read
        self.device = device  # the worker's (worker/device.py): where a spec's device auto trains
        self.cache = cache
        self.worker_id = worker_id
        self.claim = claim
        self.dir = Path(work_dir) / f"run-{claim.run}" / f"attempt-{claim.attempt}"
        self.checkpoint_path = self.dir / "checkpoint.pt"
        self.flags = StopFlags(shutdown=shutdown)
        self.live = live or LiveProxy()
        self.session = RunSession(client, claim, worker_id, self.flags, metric_seconds=metric_seconds)
        self.heartbeat = Heartbeat(self.session.heartbeat, client, self.flags, claim.run, claim.heartbeat_seconds)
        self.recording = RecordingUpload(self.session, self.dir / f"segment-{claim.segment}.rrd", self.live,
                                         every=upload_seconds)
        self.callbacks: RunCallbacks | None = None  # while and after the loop trains
        self.upload_wait_seconds = 0.0

    @property
    def done_iteration(self) -> int:
        return self.callbacks.done_iteration if self.callbacks else 0

    def run(self) -> str:
        """Train the run; returns how it ended: succeeded, failed, cancelled, lost or released."""
        root = logging.getLogger("crossview")
        root.addHandler(self.session.log)
        self.heartbeat.start()
        try:
            return self._train()
        except LeaseLost:
            if self.flags.cancelled.is_set():
                log.info("run %s: stopped after iteration %s (cancelled)", self.claim.run, self.done_iteration)
                return "cancelled"
            return "lost"
        except Exception as exc:  # noqa: BLE001 - any failure of the run is reported as its result
            tail = "".join(traceback.format_exception(exc))[-8000:]
            log.error("run %s failed: %s", self.claim.run, exc)
            if self.flags.lost.is_set():
                return "lost"
            try:
                self.session.send_metrics()
                self.heartbeat.stop()
                self.session.result("failed", error=tail)
            except (LeaseLost, ServerUnreachable) as again:
                log.warning("run %s: could not report the failure: %s", self.claim.run, again)
                return "lost"
            return "failed"
        finally:
            self.heartbeat.stop()
            root.removeHandler(self.session.log)

    def _fetch(self):
        """The run's spec on its materialized rig folder, and its resume state, from the server."""
        from crossview.train.checkpoint import load_checkpoint
        from crossview.train.spec import parse_init, spec_from_dict

        manifest = self.client.json("GET", self.claim.manifest_url)
        rig_dir = self.cache.materialize(self.client, manifest, self.cache.root / "rigs" / manifest["hash"])
        spec = spec_from_dict({**self.claim.spec, "rig": str(rig_dir), "method": self.claim.method,
                               "labeled_cameras": list(self.claim.labeled_cameras), "labeled_count": None})
        # Before anything reads them: the spec's file paths inside the operator's folders, resolved.
        spec = checked_spec(spec, self.weights_dirs)
        if spec.device == "auto":  # follows the worker's device (--device, pinned by serve --gpus)
            spec = spec.model_copy(update={"device": self.device})
        resume = None
        if self.claim.resume is not None:
            path = self.cache.fetch(self.client, self.claim.resume.sha256)
            resume = load_checkpoint(path)
            log.info("run %s: resuming from the checkpoint of iteration %s", self.claim.run, resume["iteration"])
        elif spec.init is not None and parse_init(spec.init).run is not None:
            spec = spec.model_copy(update={"init": str(self._init_checkpoint(spec.init))})
        return spec, resume

    def _init_checkpoint(self, init: str) -> Path:
        """``init: run:ID`` resolved through the API to that run's latest checkpoint, fetched into
        the cache by its hash (server/services/init_source.py). A resumed run needs none: its own
        checkpoint holds every weight."""
        from crossview.train.spec import SpecError
        from crossview.wire import CheckpointRef

        try:
            reply = self.session.write("POST", "init", json=self.session.lease)
        except LeaseLost:
            raise
        except ApiError as exc:
            raise SpecError(str(exc.detail), ["init"]) from None
        ref = CheckpointRef.model_validate(reply)
        path = self.cache.fetch(self.client, ref.sha256)
        log.info("run %s: starts from %s: its checkpoint of iteration %s (sha256 %s)", self.claim.run, init,
                 ref.iteration, ref.sha256)
        return path

    def _train(self) -> str:
        from crossview.recording import RunRecorder
        from crossview.train import loop
        from crossview.train.data import load_rig_data

        self.dir.mkdir(parents=True, exist_ok=True)
        log.info("run %s: attempt %s on worker %s", self.claim.run, self.claim.attempt, self.worker_id)
        fetch_started = time.perf_counter()
        spec, resume = self._fetch()
        log.info("run %s: training on %s (spec device %s)", self.claim.run, spec.device,
                 self.claim.spec.get("device", "auto"))
        # From here to the recording's close is what ``crossview train`` times as its
        # ``wall_seconds`` (crossview/train/offline.py): data, priors, the loop, its recording and
        # checkpoints. The worker's uploads inside that span count; fetching before it and the
        # predictions after it are timed apart (benchmarks/service_workers.py compares the two).
        times = Timings(fetch_started, started=time.perf_counter())
        data, eval_set = load_rig_data(spec.rig, spec.labeled_cameras, size=spec.input_size, frames=spec.frames,
                                       crop_margin=spec.crop_margin, crop_mode=spec.crop_mode)
        # The bootstrap of the prior may train for a while: a cancel, a lost lease or SIGTERM
        # stops it too, and then the run stops before its first iteration.
        priors = loop.prepare_priors(spec, data, resume=resume, should_stop=self.flags.any)
        if self.flags.any():
            return self._stop_before_training()
        uploads = Uploads(f"uploads-{self.claim.run}")
        try:
            live_url = self.live.url_for(self.claim.live_url, self.claim.run)
            with RunRecorder(self.recording.path, self.claim.recording_id, live_url=live_url) as recorder:
                # A rig of several classes: its annotation context names each in its colour.
                from crossview.formats.rig_folder import RigFolder

                recorder.log_rig(data.cameras, data.roi, classes=RigFolder.open(spec.rig).rig.classes)
                self.recording.queue(uploads, recorder)
                self.callbacks = RunCallbacks(self.session, uploads, recorder, self.recording, self.checkpoint_path,
                                              done_iteration=int(resume["iteration"]) if resume else 0)
                result = loop.train(spec, data, eval_set, self.callbacks.hooks(), resume=resume, priors=priors)
                if result.cancelled or self.flags.lost.is_set() or self.flags.cancelled.is_set() or uploads.failed:
                    return self._stopped(uploads, recorder)
            # Trained, and the recorder closed (its footer written): where `crossview train`'s
            # wall_seconds ends. The writes still queued are the worker's tail (finish_seconds).
            times.trained = time.perf_counter()
            times.server_write_seconds, times.upload_wait_seconds = self.session.write_seconds, uploads.waited
            uploads.drain()
        finally:
            uploads.close()
            self.upload_wait_seconds = uploads.waited
        return self._succeed(spec, result, times)

    def _succeed(self, spec, result, times: Timings) -> str:
        """Send the rest of the recording, then the metrics, predictions and result."""
        self.recording.send()
        self.session.send_metrics()
        predictions = upload_predictions(self.session, self.dir, self.checkpoint_path, spec)
        suggestions = rank_suggestions(self.checkpoint_path, spec)
        summary = run_summary(self.claim, spec, result, times, predictions, suggestions)
        self.heartbeat.stop()  # the result ends the lease: a heartbeat after it would be refused
        self.session.result("succeeded", result=summary)
        log.info("run %s: succeeded", self.claim.run)
        return "succeeded"

    def _stopped(self, uploads: Uploads, recorder) -> str:
        """The loop stopped early: a cancel, a lost lease, a failed write or SIGTERM."""
        uploads.drain()  # raises what a write raised: a 409 (cancel, lost lease), the server gone
        if self.flags.lost.is_set():
            return "lost"
        if self.flags.cancelled.is_set():
            log.info("run %s: stopped after iteration %s (cancelled)", self.claim.run, self.done_iteration)
            return "cancelled"
        # Neither flag, and no failed write (drain raised it): the loop saw SIGTERM.
        return self._release(recorder)

    def _stop_before_training(self) -> str:
        """Stopped during the prior's bootstrap: nothing trained, nothing to checkpoint."""
        if self.flags.lost.is_set():
            return "lost"
        if self.flags.cancelled.is_set():
            log.info("run %s: stopped before its first iteration (cancelled)", self.claim.run)
            return "cancelled"
        self.heartbeat.stop()
        self.session.release()
        log.info("run %s: released before its first iteration", self.claim.run)
        return "released"

    def _release(self, recorder) -> str:
        """On SIGTERM: checkpoint the last finished iteration, send everything, release the lease."""
        self.session.send_metrics()
        recorder.close()
        self.recording.send()
        if self.callbacks.checkpoint_after_stop():
            upload_checkpoint(self.session, self.checkpoint_path, self.done_iteration)
        self.heartbeat.stop()
        self.session.release()
        log.info("run %s: released after iteration %s", self.claim.run, self.done_iteration)
        return "released"
