"""One claimed run, start to end: fetch its data, train it with the library's loop, and wire the
loop's callbacks to the server (DESIGN.md, "Runs").

    metrics      buffered, sent in batches (idempotent by run, name, iteration) every few seconds,
                 before each checkpoint and at the end
    recording    the attempt's .rrd (segment = attempt) appended to the server in chunks at an
                 offset, at least every ``upload_seconds`` and at the end
    checkpoints  uploaded as they are written; the latest resumes the run after a lapsed lease
    cancellation seen in the heartbeat reply; a 409 on any write means the lease was lost
    log tail     the last lines of this run's log, sent with the metric batches
    result       succeeded with the final metrics, or failed with the traceback's tail

A heartbeat thread renews the lease every ``heartbeat_seconds``. The loop asks ``should_stop``
before each iteration, so a cancel, a lost lease or SIGTERM stops it between iterations.
"""
from __future__ import annotations

import collections
import dataclasses
import io
import logging
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from worker.cache import BlobCache
from worker.client import LeaseLost, ServerClient, ServerUnreachable
from worker.live import LiveProxy
from worker.uploads import Uploads

log = logging.getLogger("crossview.worker")

METRIC_BATCH = 1000
LOG_LINES = 200


@dataclass
class Claim:
    """What the server's claim reply says (server/api/schemas/worker.py ClaimRead)."""

    run: int
    attempt: int
    recording_id: str
    segment: int
    spec: dict
    method: str
    labeled_cameras: list[str]
    manifest_hash: str
    manifest_url: str
    resume: dict | None
    heartbeat_seconds: float
    lease_seconds: float
    live_url: str | None = None  # the server's rerun gRPC proxy (crossview serve --live); older servers send none

    @classmethod
    def of(cls, reply: dict) -> "Claim":
        fields = cls.__dataclass_fields__
        required = [k for k, f in fields.items() if f.default is dataclasses.MISSING]
        return cls(**{k: reply[k] for k in required}, **{k: reply[k] for k in fields if k not in required and k in reply})


@dataclass
class StopFlags:
    """Why the run should stop; set by the heartbeat thread and the signal handler."""

    cancelled: threading.Event = field(default_factory=threading.Event)
    lost: threading.Event = field(default_factory=threading.Event)
    shutdown: threading.Event = field(default_factory=threading.Event)
    lost_reason: str = ""

    def any(self) -> bool:
        return self.cancelled.is_set() or self.lost.is_set() or self.shutdown.is_set()


class _RunLog(logging.Handler):
    """The last LOG_LINES lines logged while this run goes (the log tail the server shows)."""

    def __init__(self):
        super().__init__(logging.INFO)
        self.lines: collections.deque[str] = collections.deque(maxlen=LOG_LINES)
        self.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(self.format(record))

    def text(self) -> str:
        return "\n".join(self.lines) + "\n"


class RunJob:
    def __init__(self, client: ServerClient, cache: BlobCache, work_dir: Path, worker_id: int, claim: Claim,
                 shutdown: threading.Event, *, upload_seconds: float = 3.0, metric_seconds: float = 2.0,
                 live: LiveProxy | None = None):
        self.client = client
        self.cache = cache
        self.worker_id = worker_id
        self.claim = claim
        self.dir = Path(work_dir) / f"run-{claim.run}" / f"attempt-{claim.attempt}"
        self.flags = StopFlags(shutdown=shutdown)
        self.upload_seconds = upload_seconds
        self.metric_seconds = metric_seconds
        self.live = live or LiveProxy()
        self.lease = {"worker": worker_id, "attempt": claim.attempt}
        self._points: list[dict] = []
        self._last_metrics_sent = time.monotonic()
        self._last_upload = time.monotonic()
        self._uploaded = 0  # bytes of the segment the server holds
        self._log = _RunLog()
        self._heartbeat_stop = threading.Event()
        self.done_iteration = 0
        self.write_seconds = 0.0  # spent waiting on the server's answers to this run's writes
        self.upload_wait_seconds = 0.0
        self._beat: threading.Thread | None = None

    # ------------------------------------------------------------------ the server calls
    def _path(self, what: str) -> str:
        return f"/api/worker/runs/{self.claim.run}/{what}"

    def _write(self, method: str, what: str, **kwargs):
        """A write under the lease. A 409 is either a cancel (which the heartbeat reply confirms)
        or a lost lease; either way the run stops and the error is re-raised."""
        started = time.perf_counter()
        try:
            return self.client.json(method, self._path(what), **kwargs)
        except LeaseLost as exc:
            if not self._confirm_cancelled():
                self._lose(str(exc.detail))
            raise
        finally:
            self.write_seconds += time.perf_counter() - started

    def _confirm_cancelled(self) -> bool:
        if self.flags.cancelled.is_set():
            return True
        try:
            reply = self.client.json("POST", self._path("heartbeat"), json=self.lease)
        except (LeaseLost, ServerUnreachable):
            return False
        if reply["state"] == "cancelled":
            self._cancel()
            return True
        return False

    def _cancel(self) -> None:
        if not self.flags.cancelled.is_set():
            log.info("run %s: cancelled by the server", self.claim.run)
            self.flags.cancelled.set()

    def _lose(self, reason: str) -> None:
        if not self.flags.lost.is_set():
            self.flags.lost_reason = reason
            self.flags.lost.set()
            log.warning("run %s: giving the run up: %s", self.claim.run, reason)

    def _heartbeats(self) -> None:
        client = self.client.clone()  # its own connections: the training thread uses the other client
        try:
            self._beat_until_stopped(client)
        finally:
            client.close()

    def _beat_until_stopped(self, client: ServerClient) -> None:
        while not self._heartbeat_stop.wait(self.claim.heartbeat_seconds):
            try:
                reply = client.json("POST", self._path("heartbeat"), json=self.lease)
            except LeaseLost as exc:
                if not self._heartbeat_stop.is_set():
                    self._lose(str(exc.detail))
                return
            except ServerUnreachable as exc:
                log.warning("run %s: heartbeat: %s", self.claim.run, exc)
                continue
            if reply["state"] == "cancelled":
                self._cancel()

    def _stop_heartbeats(self) -> None:
        self._heartbeat_stop.set()
        if self._beat is not None and self._beat is not threading.current_thread():
            self._beat.join(timeout=self.claim.heartbeat_seconds + 65)

    def send_metrics(self) -> None:
        """The buffered points and the log tail, now (outside training; inside it, see queue_metrics)."""
        points, self._points = self._points, []
        self._send_points(points, self._log.text())
        self._last_metrics_sent = time.monotonic()

    def _send_points(self, points: list[dict], log_text: str) -> None:
        for start in range(0, len(points), METRIC_BATCH):
            self._write("POST", "metrics", json={**self.lease, "points": points[start:start + METRIC_BATCH]})
        self._write("PUT", "log", json={**self.lease, "text": log_text})

    def upload_recording(self, path: Path, size: int | None = None) -> None:
        """Send the segment's bytes past what the server holds, up to ``size`` (default: the
        file's size now; the file was flushed up to there)."""
        size = path.stat().st_size if size is None else size
        if size > self._uploaded:
            with open(path, "rb") as fh:
                fh.seek(self._uploaded)
                data = fh.read(size - self._uploaded)
            reply = self._write("PUT", f"recording/{self.claim.segment}", content=data,
                                params={**self.lease, "offset": self._uploaded},
                                headers={"Content-Type": "application/octet-stream"})
            self._uploaded = reply["offset"] + reply["size"]
        self._last_upload = time.monotonic()

    def upload_checkpoint(self, path: Path, iteration: int, data: bytes | None = None) -> None:
        self._write("PUT", "checkpoint", content=path.read_bytes() if data is None else data,
                    params={**self.lease, "iteration": iteration},
                    headers={"Content-Type": "application/octet-stream"})

    # While training, the same writes go through the run's upload thread (worker/uploads.py):
    # the training thread hands them over and goes on.
    def queue_metrics(self, uploads: Uploads) -> None:
        points, self._points = self._points, []
        uploads.submit(self._send_points, points, self._log.text())
        self._last_metrics_sent = time.monotonic()

    def queue_recording(self, uploads: Uploads, recorder, path: Path) -> None:
        if recorder.streaming_live and not self.live.check(recorder.live_url):
            recorder.stop_live(reason=None)  # the proxy went away (check warned): the file goes on
        recorder.flush()  # the file holds everything logged so far: send up to its size now
        uploads.submit(self.upload_recording, path, path.stat().st_size)
        self._last_upload = time.monotonic()

    # ------------------------------------------------------------------ the run
    def run(self) -> str:
        """Train the run; returns how it ended: succeeded, failed, cancelled, lost or released."""
        root = logging.getLogger("crossview")
        root.addHandler(self._log)
        self._beat = threading.Thread(target=self._heartbeats, name=f"heartbeat-{self.claim.run}", daemon=True)
        self._beat.start()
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
                self.send_metrics()
                self._stop_heartbeats()
                self._write("POST", "result", json={**self.lease, "state": "failed", "error": tail})
            except (LeaseLost, ServerUnreachable) as again:
                log.warning("run %s: could not report the failure: %s", self.claim.run, again)
                return "lost"
            return "failed"
        finally:
            self._stop_heartbeats()
            root.removeHandler(self._log)

    def _fetch(self):
        """The run's spec on its materialized rig folder, and its resume state, from the server."""
        from crossview.train.checkpoint import load_checkpoint
        from crossview.train.spec import spec_from_dict

        manifest = self.client.json("GET", self.claim.manifest_url)
        rig_dir = self.cache.materialize(self.client, manifest, self.cache.root / "rigs" / manifest["hash"])
        spec = spec_from_dict({**self.claim.spec, "rig": str(rig_dir), "method": self.claim.method,
                               "labeled_cameras": list(self.claim.labeled_cameras), "labeled_count": None})
        resume = None
        if self.claim.resume is not None:
            path = self.cache.fetch(self.client, self.claim.resume["sha256"])
            resume = load_checkpoint(path)
            log.info("run %s: resuming from the checkpoint of iteration %s", self.claim.run, resume["iteration"])
        return spec, resume

    def _train(self) -> str:
        from crossview.recording import RunRecorder, ViewLog
        from crossview.train import loop
        from crossview.train.checkpoint import save_checkpoint
        from crossview.train.data import load_rig_data

        self.dir.mkdir(parents=True, exist_ok=True)
        log.info("run %s: attempt %s on worker %s", self.claim.run, self.claim.attempt, self.worker_id)
        fetch_started = time.perf_counter()
        spec, resume = self._fetch()
        # From here to the recording's close is what ``crossview train`` times as its
        # ``wall_seconds`` (crossview/train/offline.py): data, priors, the loop, its recording and
        # checkpoints. The worker's uploads inside that span count; fetching before it and the
        # predictions after it are timed apart (benchmarks/service_workers.py compares the two).
        started = time.perf_counter()
        data, eval_set = load_rig_data(spec.rig, spec.labeled_cameras, size=spec.input_size, frames=spec.frames,
                                       crop_margin=spec.crop_margin, crop_mode=spec.crop_mode)
        # The bootstrap of the prior may train for a while: a cancel, a lost lease or SIGTERM
        # stops it too, and then the run stops before its first iteration.
        priors = loop.prepare_priors(spec, data, resume=resume, should_stop=self.flags.any)
        if self.flags.any():
            return self._stop_before_training()
        rrd_path = self.dir / f"segment-{self.claim.segment}.rrd"
        checkpoint_path = self.dir / "checkpoint.pt"
        loop_state: dict = {}  # the loop's model / optimizer / generators, as it trains them (see _release)
        self.done_iteration = int(resume["iteration"]) if resume else 0

        uploads = Uploads(f"uploads-{self.claim.run}")
        try:
            live_url = self.live.url_for(self.claim.live_url, self.claim.run)
            with RunRecorder(rrd_path, self.claim.recording_id, live_url=live_url) as recorder:
                recorder.log_rig(data.cameras, data.roi)
                self.queue_recording(uploads, recorder, rrd_path)

                def on_metrics(iteration: int, values: dict) -> None:
                    self._points += [{"name": k, "iteration": iteration, "value": float(v)} for k, v in values.items()]
                    self.done_iteration = iteration
                    if iteration % 10 == 0 or any(k.startswith("metric/") for k in values):
                        recorder.log_scalars(iteration, values)
                    now = time.monotonic()
                    if now - self._last_metrics_sent >= self.metric_seconds or len(self._points) >= METRIC_BATCH:
                        self.queue_metrics(uploads)
                    if now - self._last_upload >= self.upload_seconds:
                        self.queue_recording(uploads, recorder, rrd_path)

                def on_record(iteration: int, views: list[dict]) -> None:
                    recorder.log_views(iteration, [ViewLog(**v) for v in views])

                def on_checkpoint(iteration: int, state: dict) -> None:
                    loop_state.update(state)
                    state = dict(state)
                    state["extra"] = {**state.get("extra", {}), "run_id": self.claim.recording_id}
                    save_checkpoint(checkpoint_path, **state)
                    # Metrics and recording first (the upload thread keeps the order): a run
                    # resumed from this checkpoint replays only the iterations after it, so
                    # everything up to it must be on the server.
                    self.queue_metrics(uploads)
                    self.queue_recording(uploads, recorder, rrd_path)
                    uploads.submit(self.upload_checkpoint, checkpoint_path, iteration, checkpoint_path.read_bytes())
                    log.info("run %s: checkpoint at iteration %s", self.claim.run, iteration)

                callbacks = loop.Callbacks(on_metrics=on_metrics, on_record=on_record, on_checkpoint=on_checkpoint,
                                           should_stop=lambda: self.flags.any() or uploads.failed)
                result = loop.train(spec, data, eval_set, callbacks, resume=resume, priors=priors)
                if result.cancelled or self.flags.lost.is_set() or self.flags.cancelled.is_set() or uploads.failed:
                    uploads.drain()  # raises what a write raised: a 409 (cancel, lost lease), the server gone
                    if self.flags.lost.is_set():
                        return "lost"
                    if self.flags.cancelled.is_set():
                        log.info("run %s: stopped after iteration %s (cancelled)", self.claim.run,
                                 self.done_iteration)
                        return "cancelled"
                    if result.cancelled:  # SIGTERM: checkpoint this iteration, then give the run back
                        return self._release(recorder, rrd_path, checkpoint_path, loop_state, self.done_iteration)
            # Trained, and the recorder closed (its footer written): where `crossview train`'s
            # wall_seconds ends. The writes still queued are the worker's tail (finish_seconds).
            trained = time.perf_counter()
            writes_in_training, waited_in_training = self.write_seconds, uploads.waited
            uploads.drain()
        finally:
            uploads.close()
            self.upload_wait_seconds = uploads.waited
        # Send the rest of the recording, then the metrics, predictions and result.
        self.upload_recording(rrd_path)
        self.send_metrics()
        predictions = self.upload_predictions(checkpoint_path, spec)
        summary = {
            "run_id": self.claim.run, "method": spec.method, "labeled_cameras": spec.labeled_cameras,
            "iterations": result.iterations_done, "cancelled": result.cancelled,
            "metrics": result.metrics.get("overall", {}), "per_camera": result.metrics.get("per_camera", {}),
            "seconds_per_iteration": result.seconds_per_iteration,
            "transfer_forward_share": result.transfer_forward_share,
            "wall_seconds": trained - started,
            "final_losses": result.losses[-1] if result.losses else {},
            "attempt": self.claim.attempt,
            # Before and after the span of wall_seconds: the manifest, blobs and checkpoint from
            # the server; the last recording bytes, metrics and the predictions to it.
            "fetch_seconds": started - fetch_started,
            "finish_seconds": time.perf_counter() - trained,
            # During wall_seconds: how long the writes took on the upload thread, and how long
            # the training thread waited on them (a full queue); the wait for the last ones
            # after it is in finish_seconds.
            "server_write_seconds": writes_in_training,
            "upload_wait_seconds": waited_in_training,
        }
        if predictions is not None:
            summary["predictions_sha256"] = predictions
        self._stop_heartbeats()  # the result ends the lease: a heartbeat after it would be refused
        self._write("POST", "result", json={**self.lease, "state": "succeeded", "result": summary})
        log.info("run %s: succeeded", self.claim.run)
        return "succeeded"

    def upload_predictions(self, checkpoint_path: Path, spec) -> str | None:
        """The final model's masks of every frame x camera (``crossview predict``), zipped and sent;
        returns the sha256 the result names. None when the run wrote no checkpoint to predict from."""
        import shutil
        import zipfile

        from crossview.predict import predict_rig
        from crossview.train.checkpoint import load_checkpoint

        if not checkpoint_path.is_file():
            return None
        out = self.dir / "predictions"
        shutil.rmtree(out, ignore_errors=True)
        from crossview.train.spec import resolve_device

        predict_rig(load_checkpoint(checkpoint_path), spec.rig, out, device=str(resolve_device(spec)), progress=False)
        archive = self.dir / "predictions.zip"
        with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as zf:
            for path in sorted(out.rglob("*")):
                if path.is_file():
                    zf.write(path, path.relative_to(out).as_posix())
        reply = self._write("PUT", "predictions", content=archive.read_bytes(), params=self.lease,
                            headers={"Content-Type": "application/zip"})
        return reply["sha256"]

    def _stop_before_training(self) -> str:
        """Stopped during the prior's bootstrap: nothing trained, nothing to checkpoint."""
        if self.flags.lost.is_set():
            return "lost"
        if self.flags.cancelled.is_set():
            log.info("run %s: stopped before its first iteration (cancelled)", self.claim.run)
            return "cancelled"
        self._stop_heartbeats()
        self._write("POST", "release", json=self.lease)
        log.info("run %s: released before its first iteration", self.claim.run)
        return "released"

    def _release(self, recorder, rrd_path: Path, checkpoint_path: Path, loop_state: dict, iteration: int) -> str:
        """On SIGTERM: checkpoint the last finished iteration, send everything, release the lease."""
        from crossview.train.checkpoint import save_checkpoint

        self.send_metrics()
        recorder.close()
        self.upload_recording(rrd_path)
        if loop_state and iteration > int(loop_state.get("iteration", 0)):
            # ``loop_state`` holds the very model, optimizer and random generators the loop trains with
            # (the loop hands them to on_checkpoint), so after the loop stopped they are the state
            # after ``iteration``: the checkpoint the loop would have written there.
            state = {**loop_state, "iteration": iteration,
                     "extra": {**loop_state.get("extra", {}), "run_id": self.claim.recording_id}}
            save_checkpoint(checkpoint_path, **state)
            self.upload_checkpoint(checkpoint_path, iteration)
        self._stop_heartbeats()
        self._write("POST", "release", json=self.lease)
        log.info("run %s: released after iteration %s", self.claim.run, iteration)
        return "released"
