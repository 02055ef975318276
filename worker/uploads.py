"""A run's uploads: the thread that sends its writes in order, and the writes of files
(the recording in chunks, checkpoints, the predictions zip).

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

The files go through the run's session (worker/session.py), as its metric batches do: the
recording as the bytes past what the server holds (``PUT .../recording/{segment}?offset=N``),
each checkpoint as it is written, and after training the final model's masks, zipped.
"""
from __future__ import annotations

import queue
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:
    from crossview.worker.live import LiveProxy
    from crossview.worker.session import RunSession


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


class RecordingUpload:
    """The attempt's ``.rrd`` (segment = attempt), appended to the server in chunks at an offset:
    at least every ``every`` seconds while training, at each checkpoint and at the end."""

    def __init__(self, session: RunSession, path: Path, live: LiveProxy, every: float = 3.0):
        self.session = session
        self.path = path
        self.live = live
        self.every = every
        self.uploaded = 0  # bytes of the segment the server holds
        self._last_upload = time.monotonic()

    def due(self, now: float) -> bool:
        return now - self._last_upload >= self.every

    def send(self, size: int | None = None) -> None:
        """Send the segment's bytes past what the server holds, up to ``size`` (default: the
        file's size now; the file was flushed up to there)."""
        size = self.path.stat().st_size if size is None else size
        if size > self.uploaded:
            with open(self.path, "rb") as fh:
                fh.seek(self.uploaded)
                data = fh.read(size - self.uploaded)
            reply = self.session.write("PUT", f"recording/{self.session.claim.segment}", content=data,
                                       params={**self.session.lease, "offset": self.uploaded},
                                       headers={"Content-Type": "application/octet-stream"})
            self.uploaded = reply["offset"] + reply["size"]
        self._last_upload = time.monotonic()

    def queue(self, uploads: Uploads, recorder) -> None:
        """While training: flush ``recorder`` and hand the new bytes to the upload thread. The
        live tee stops here when its proxy went away (worker/live.py); the file goes on."""
        if recorder.streaming_live and not self.live.check(recorder.live_url):
            recorder.stop_live(reason=None)  # the proxy went away (check warned): the file goes on
        recorder.flush()  # the file holds everything logged so far: send up to its size now
        uploads.submit(self.send, self.path.stat().st_size)
        self._last_upload = time.monotonic()


def upload_checkpoint(session: RunSession, path: Path, iteration: int, data: bytes | None = None) -> None:
    """The checkpoint of ``iteration`` (its bytes read now when ``data`` is None): the latest
    resumes the run after a lapsed lease."""
    session.write("PUT", "checkpoint", content=path.read_bytes() if data is None else data,
                  params={**session.lease, "iteration": iteration},
                  headers={"Content-Type": "application/octet-stream"})


def upload_predictions(session: RunSession, work_dir: Path, checkpoint_path: Path, spec) -> str | None:
    """The final model's masks of every frame x camera (``crossview predict``), zipped and sent;
    returns the sha256 the result names. None when the run wrote no checkpoint to predict from."""
    import shutil
    import zipfile

    from crossview.predict import predict_rig
    from crossview.train.checkpoint import load_checkpoint
    from crossview.train.spec import resolve_device

    if not checkpoint_path.is_file():
        return None
    out = work_dir / "predictions"
    shutil.rmtree(out, ignore_errors=True)
    predict_rig(load_checkpoint(checkpoint_path), spec.rig, out, device=str(resolve_device(spec)), progress=False)
    archive = work_dir / "predictions.zip"
    with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(out.rglob("*")):
            if path.is_file():
                zf.write(path, path.relative_to(out).as_posix())
    reply = session.write("PUT", "predictions", content=archive.read_bytes(), params=session.lease,
                          headers={"Content-Type": "application/zip"})
    return reply["sha256"]
