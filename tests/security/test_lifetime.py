"""Issue 20, point 8 (lifetime): what a long-lived store with several server processes keeps.

- A blob file is removed only when no committed row names it and it is older than the grace
  period (``CROSSVIEW_BLOB_GRACE_SECONDS``), whichever of several ``crossview serve`` processes on
  one data folder and one database wrote it, failed, or collects.
- ``blobs/.tmp`` is swept at start of what is older than the grace period.
- A growing recording is served without rewriting what was served before (bytes written stay
  linear in its size), with the same bytes and ranges as before.
- A manifest change stores rows for what changed only; every version reads as it was written.
- A failed check tells the client which frame and view, and keeps the traceback in the log.

Real ``crossview serve`` processes on SQLite and Postgres; counts, never timings
(docs/security/lifetime.md).
"""
from __future__ import annotations

import io
import json
import os
import threading
import time
import zipfile
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
from sqlalchemy import func, select

from tests.server.conftest import serve_process as serve_with_timeout
from tests.server.rigdata import (create_rig, image_path, loaded_rig, mask_path, rig_json, upload_calibration,
                                  upload_frames)
from tests.support.servers import serve_log
from tests.worker.service import wait_for

TINY = {"preset": "tiny", "iterations": 5, "input_size": 32}
NO_WORKERS = ("--workers", "0")


# ------------------------------------------------------------------------------ helpers
def serve_process(settings, *args: str, env: dict | None = None):
    """``crossview serve`` as a process; a start may take minutes on a loaded machine."""
    return serve_with_timeout(settings, *args, env=env, timeout=300)


def client(url: str) -> httpx.Client:
    return httpx.Client(base_url=url, timeout=120)


def blob_files(settings) -> dict[str, int]:
    """sha256 -> inode of every published blob file of the data folder."""
    root = Path(settings.data_dir) / "blobs"
    out = {}
    for folder in root.glob("[0-9a-f][0-9a-f]"):
        for path in folder.iterdir():
            if path.is_file():
                out[folder.name + path.name] = path.stat().st_ino
    return out


def temporary_files(settings) -> set[str]:
    tmp = Path(settings.data_dir) / "blobs" / ".tmp"
    return {p.name for p in tmp.iterdir()} if tmp.is_dir() else set()


def referenced_blobs(services) -> set[str]:
    """Every sha256 a committed row names: images, thumbnails, masks, recording chunks,
    checkpoints and the predictions a run's result names."""
    from crossview.server.store.models import Checkpoint, Image, Mask, RecordingChunk, Run

    with services.db.read() as s:
        named = set(s.scalars(select(Image.blob_sha256))) | set(s.scalars(select(Image.thumbnail_sha256)))
        named |= set(s.scalars(select(Mask.blob_sha256))) | set(s.scalars(select(RecordingChunk.blob_sha256)))
        named |= set(s.scalars(select(Checkpoint.blob_sha256)))
        named |= {(r or {}).get("predictions_sha256") for r in s.scalars(select(Run.result))} - {None}
    return named


def blob_rows(services) -> set[str]:
    from crossview.server.store.models import Blob

    with services.db.read() as s:
        return set(s.scalars(select(Blob.sha256)))


def served_blobs(api, manifest: dict) -> dict[str, int]:
    """Every blob a manifest names (images, their thumbnails, masks), as the server answers for it."""
    urls = [e["url"] for e in manifest["images"] + manifest["masks"]] + [e["thumbnail_url"] for e in manifest["images"]]
    return {url: api.get(url).status_code for url in urls}


def database_with_options(settings, sqlite_busy_ms: int, postgres_lock_timeout_ms: int) -> dict:
    """Environment for a server whose writes give up after a short wait for a lock."""
    url = settings.resolved_database_url
    if url.startswith("sqlite"):
        return {"CROSSVIEW_SQLITE_BUSY_TIMEOUT_MS": str(sqlite_busy_ms)}
    join = "&" if "?" in url else "?"
    return {"CROSSVIEW_DATABASE_URL": f"{url}{join}options=-c%20lock_timeout%3D{postgres_lock_timeout_ms}"}


@contextmanager
def writes_held(settings):
    """Hold the database's write lock (SQLite) or the blobs table (Postgres) until the block ends:
    every server's write transaction waits for it."""
    url = settings.resolved_database_url
    if url.startswith("sqlite"):
        import sqlite3

        connection = sqlite3.connect(url.removeprefix("sqlite:///"), isolation_level=None, timeout=60)
        connection.execute("BEGIN IMMEDIATE")
        try:
            yield
        finally:
            connection.execute("ROLLBACK")
            connection.close()
        return
    import psycopg

    connection = psycopg.connect(url.replace("postgresql+psycopg://", "postgresql://"))
    try:
        connection.execute("LOCK TABLE blobs IN EXCLUSIVE MODE")
        yield
    finally:
        connection.rollback()
        connection.close()


def post_in_thread(api, path: str, **kwargs) -> tuple[threading.Thread, dict]:
    reply: dict = {}

    def send():
        try:
            reply["response"] = api.post(path, **kwargs)
        except httpx.HTTPError as exc:  # noqa: PERF203 - the answer is what the test looks at
            reply["error"] = exc

    thread = threading.Thread(target=send, daemon=True)
    thread.start()
    return thread, reply


def wait_for_publishing(settings, timeout: float = 5.0) -> None:
    """Until a temporary file appeared in blobs/.tmp and went (a server staged and published), or
    ``timeout`` seconds when it came and went between two looks."""
    deadline, seen = time.monotonic() + timeout, set()
    while time.monotonic() < deadline:
        now = temporary_files(settings)
        if seen and not now & seen:
            return
        seen |= now
        time.sleep(0.01)


def frame_upload(folder: Path, camera: str, frame: int) -> dict:
    path = image_path(folder, camera, frame)
    return {"files": [("files", (path.name, path.read_bytes(), "image/png"))],
            "data": {"camera": [camera], "frame": [str(frame)]}}


class HttpWorker:
    """A worker over HTTP: register, claim, and the writes of the attempt it holds."""

    def __init__(self, url: str, name: str = "w"):
        self.api = client(url)
        reply = self.api.post("/api/worker/register", json={"name": name, "host": "h", "device": "cpu",
                                                            "torch_version": "x"})
        assert reply.status_code == 201, reply.text
        self.id = reply.json()["id"]

    def claim(self) -> "HttpWorker":
        reply = self.api.post("/api/worker/claim", json={"worker": self.id})
        assert reply.status_code == 200, reply.text
        body = reply.json()
        self.run, self.attempt, self.offset = body["run"], body["attempt"], 0
        return self

    @property
    def lease(self) -> dict:
        return {"worker": self.id, "attempt": self.attempt}

    def chunk(self, data: bytes) -> None:
        reply = self.api.put(f"/api/worker/runs/{self.run}/recording/{self.attempt}", content=data,
                             params={**self.lease, "offset": self.offset},
                             headers={"Content-Type": "application/octet-stream"})
        assert reply.status_code == 200, reply.text
        self.offset += len(data)

    def checkpoint(self, iteration: int, data: bytes) -> None:
        reply = self.api.put(f"/api/worker/runs/{self.run}/checkpoint", content=data,
                             params={**self.lease, "iteration": iteration},
                             headers={"Content-Type": "application/octet-stream"})
        assert reply.status_code in (200, 201), reply.text

    def predictions(self, text: str) -> str:
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w") as archive:
            archive.writestr("predictions.json", text)
        reply = self.api.put(f"/api/worker/runs/{self.run}/predictions", content=buffer.getvalue(),
                             params=self.lease, headers={"Content-Type": "application/zip"})
        assert reply.status_code in (200, 201), reply.text
        return reply.json()["sha256"]

    def release(self) -> None:
        reply = self.api.post(f"/api/worker/runs/{self.run}/release", json=self.lease)
        assert reply.status_code == 200, reply.text

    def succeed(self, result: dict) -> None:
        reply = self.api.post(f"/api/worker/runs/{self.run}/result", json={**self.lease, "state": "succeeded",
                                                                           "result": result})
        assert reply.status_code == 200, reply.text


def queue_one_run(api, rig: str) -> int:
    reply = api.post("/api/comparisons", json={"rig": rig, "base_spec": TINY, "methods": ["no_aug"],
                                               "labeled": [1]})
    assert reply.status_code == 201, reply.text
    runs = api.get("/api/runs", params={"comparison": reply.json()["id"]}).json()["runs"]
    return runs[0]["id"]


# ------------------------------------------------------------------------------ blobs
def test_a_blob_another_server_committed_survives_this_server_s_failed_transaction(settings, services,
                                                                                   synth_folder):
    """Server A publishes an image's files and then fails (its write gives up on a lock); server B,
    on the same folder and database, uploads the same image meanwhile, finds the files there and
    commits rows naming them. A's clean-up must not take B's files (it did: A's in-flight counter
    is A's own)."""
    impatient = database_with_options(settings, sqlite_busy_ms=8000, postgres_lock_timeout_ms=8000)
    with serve_process(settings, *NO_WORKERS) as url_b:
        b = client(url_b)
        rig = create_rig(b, "dome")
        upload_calibration(b, rig["id"], synth_folder)
        with serve_process(settings, *NO_WORKERS, env=impatient) as url_a:
            a = client(url_a)
            before = set(blob_files(settings))
            with writes_held(settings):
                thread_a, reply_a = post_in_thread(a, f"/api/rigs/{rig['id']}/frames",
                                                   **frame_upload(synth_folder, "cam00", 0))
                wait_for(lambda: set(blob_files(settings)) - before, 60, "server A to publish the image's files")
                thread_b, reply_b = post_in_thread(b, f"/api/rigs/{rig['id']}/frames",
                                                   **frame_upload(synth_folder, "cam00", 0))
                # B stages its copies in blobs/.tmp and takes them away at its publishing, before A gives up.
                wait_for_publishing(settings)
                thread_a.join(120)
                assert "response" in reply_a and reply_a["response"].status_code != 200, reply_a
            thread_b.join(120)
            assert reply_b["response"].status_code == 200, reply_b["response"].text
            manifest = b.get(f"/api/rigs/{rig['id']}/manifest").json()
            assert len(manifest["images"]) == 1
            assert set(served_blobs(a, manifest).values()) == {200}
            assert set(served_blobs(b, manifest).values()) == {200}
    assert referenced_blobs(services) <= set(blob_files(settings))


def test_the_collector_removes_what_no_committed_row_names_once_past_the_grace_period(settings, services,
                                                                                       synth_folder):
    """Deleted rigs, an upload that failed and a run's blobs: after the grace period the collector
    of a real server removes the files and rows nothing names, and keeps every file a committed row
    names (images, thumbnails, masks of the rig that remains, a run's chunks, checkpoint and
    predictions) and everything younger than the grace period."""
    grace = 8.0
    env = {"CROSSVIEW_BLOB_GRACE_SECONDS": str(grace), "CROSSVIEW_BLOB_GC_SECONDS": "0.5"}
    with serve_process(settings, *NO_WORKERS, env=env) as url:
        api = client(url)
        kept = loaded_rig(api, synth_folder, "kept")
        gone = loaded_rig(api, synth_folder, "gone")  # the same files as "kept", named twice
        only_gone = create_rig(api, "only-gone")
        upload_calibration(api, only_gone["id"], synth_folder)
        upload_frames(api, only_gone["id"], synth_folder, ["cam01"], [1])
        # A mask only "only-gone" names: frame 1 of cam01 flipped.
        import numpy as np
        from PIL import Image as PILImage

        flipped = np.asarray(PILImage.open(mask_path(synth_folder, "cam01", 1)))[::-1].copy()
        buffer = io.BytesIO()
        PILImage.fromarray(flipped).save(buffer, format="PNG")
        assert api.post(f"/api/rigs/{only_gone['id']}/masks", data={"camera": ["cam01"], "frame": ["1"]},
                        files=[("files", ("m.png", buffer.getvalue(), "image/png"))]).status_code == 200
        only_gone_blobs = {e["sha256"] for e in api.get(f"/api/rigs/{only_gone['id']}/manifest").json()["masks"]}
        root = Path(settings.data_dir) / "blobs"

        def mtime(sha: str) -> float:
            return (root / sha[:2] / sha[2:]).stat().st_mtime

        born = {sha: mtime(sha) for sha in only_gone_blobs}  # the files' age, while a rig still names them
        run = queue_one_run(api, "kept")
        worker = HttpWorker(url).claim()
        assert worker.run == run
        worker.chunk(b"R" * 1000)
        worker.checkpoint(1, b"C" * 2000)
        predicted = worker.predictions('{"images": []}')
        worker.succeed({"predictions_sha256": predicted})
        unnamed = HttpWorker(url, "w2")  # predictions a worker uploaded and no result names
        run2 = queue_one_run(api, "kept")
        unnamed.claim()
        assert unnamed.run == run2
        orphan = unnamed.predictions('{"orphan": true}')
        born[orphan] = mtime(orphan)
        assert api.delete(f"/api/rigs/{gone['id']}").status_code == 204
        assert api.delete(f"/api/rigs/{only_gone['id']}").status_code == 204
        # A file a failed upload left, with no row (an old one, and one written just now).
        stray_old, stray_new = "ab" + "0" * 62, "ab" + "1" * 62
        for sha in (stray_old, stray_new):
            (root / "ab").mkdir(exist_ok=True)
            (root / "ab" / sha[2:]).write_bytes(b"stray")
        old = time.time() - 10 * grace
        os.utime(root / "ab" / stray_old[2:], (old, old))
        born[stray_old] = old
        named = referenced_blobs(services)
        assert only_gone_blobs and orphan not in named and not (only_gone_blobs & named)
        # Watch every file nothing names until those that may go are gone: none is ever seen
        # missing before it is older than the grace period (the young stray file is kept young).
        doomed = set(born)
        missing: dict[str, float] = {}
        deadline = time.monotonic() + 120 + 3 * grace
        while set(missing) != doomed:
            assert time.monotonic() < deadline, f"the collector left {doomed - set(missing)}"
            os.utime(root / "ab" / stray_new[2:])
            now, present = time.time(), set(blob_files(settings))
            missing.update({sha: now for sha in doomed - present - set(missing)})
            time.sleep(0.05)
        assert {sha: missing[sha] >= born[sha] + grace for sha in doomed} == {sha: True for sha in doomed}
        files = set(blob_files(settings))
        assert named <= files
        # A file leaves the blob folder when the collector takes it into its trash, before the
        # transaction that deletes its row commits (server/store/blob_gc.py, steps 2-3): the rows
        # go within the pass, which a loaded machine can stretch (CI-like run, 2026-12-21).
        gone_rows = time.monotonic() + 60
        while leftover := ({orphan} | only_gone_blobs) & blob_rows(services):
            assert time.monotonic() < gone_rows, f"rows the collector left: {leftover}"
            time.sleep(0.05)
        assert stray_new in files
        assert set(served_blobs(api, api.get(f"/api/rigs/{kept['id']}/manifest").json()).values()) == {200}
        assert api.get(f"/api/runs/{run}/recording.rrd").content == b"R" * 1000
        assert api.get(f"/api/runs/{run}/checkpoint").content == b"C" * 2000
        assert api.get(f"/api/runs/{run}/predictions", params={"format": "coco"}).json() == {"images": []}


def test_one_server_uploads_while_another_collects_and_no_committed_row_loses_its_file(settings, services,
                                                                                       synth_folder):
    """Server B uploads the same image to a fresh rig and deletes the rig, again and again, while
    server A collects every half second with a short grace period: the image's files are the
    old unreferenced files B finds when it uploads. Every committed image row keeps its files,
    and once the last rig is gone and the grace period passed, the files go."""
    grace = 4.0
    env = {"CROSSVIEW_BLOB_GRACE_SECONDS": str(grace), "CROSSVIEW_BLOB_GC_SECONDS": "0.2"}
    with serve_process(settings, *NO_WORKERS, env=env) as url_a, \
            serve_process(settings, *NO_WORKERS, env={**env, "CROSSVIEW_BLOB_GC_SECONDS": "3600"}) as url_b:
        a, b = client(url_a), client(url_b)
        names = set()
        for k in range(8):
            rig = create_rig(b, f"round{k}")
            upload_calibration(b, rig["id"], synth_folder)
            reply = b.post(f"/api/rigs/{rig['id']}/frames", **frame_upload(synth_folder, "cam00", 0))
            assert reply.status_code == 200, reply.text
            manifest = b.get(f"/api/rigs/{rig['id']}/manifest").json()
            names |= {manifest["images"][0]["sha256"], manifest["images"][0]["thumbnail_url"].rsplit("/", 1)[1]}
            assert set(served_blobs(a, manifest).values()) == {200}, k
            assert referenced_blobs(services) <= set(blob_files(settings)), k
            assert b.delete(f"/api/rigs/{rig['id']}").status_code == 204
            if k % 2:
                time.sleep(grace + 0.5)  # past the grace period: A may take the files now
        assert len(names) == 2
        wait_for(lambda: not names & set(blob_files(settings)), 60 + 3 * grace, "A to collect the image's files")
        assert not names & blob_rows(services)


def test_stale_temporary_files_are_swept_at_start_and_young_ones_kept(settings, services):
    tmp = Path(settings.data_dir) / "blobs" / ".tmp"
    tmp.mkdir(parents=True, exist_ok=True)
    for name in ("blob-old", "blob-young", "spool-old"):
        (tmp / name).write_bytes(b"x" * 100)
    old = time.time() - 2 * 3600
    os.utime(tmp / "blob-old", (old, old))
    os.utime(tmp / "spool-old", (old, old))
    for folder, age in (("video-old", old), ("video-young", None)):  # an upload's work folder
        (tmp / folder).mkdir()
        (tmp / folder / "upload.mp4").write_bytes(b"x" * 100)
        (tmp / folder / "frame.png").write_bytes(b"x" * 10)
        os.utime(tmp / folder / "upload.mp4", (old, old))
        if age is not None:
            os.utime(tmp / folder / "frame.png", (age, age))
            os.utime(tmp / folder, (age, age))
        else:
            os.utime(tmp / folder, (old, old))  # the folder is old, a file in it was written just now
    with serve_process(settings, *NO_WORKERS, env={"CROSSVIEW_BLOB_GRACE_SECONDS": "3600"}):
        assert temporary_files(settings) == {"blob-young", "video-young"}


# ------------------------------------------------------------------------------ recordings
class CacheWrites:
    """Bytes the server wrote under ``<data dir>/recordings/``: every file seen there, once per
    (inode, size, modification time) (a rename keeps all three), summed. A file rewritten whole
    counts its whole size again."""

    def __init__(self, settings):
        self.root = Path(settings.data_dir) / "recordings"
        self.seen: set[tuple[int, int, int]] = set()

    def look(self) -> None:
        if not self.root.is_dir():
            return
        for path in self.root.rglob("*"):
            try:
                st = path.stat()
            except FileNotFoundError:
                continue
            if path.is_file():
                self.seen.add((st.st_ino, st.st_size, st.st_mtime_ns))

    @property
    def total(self) -> int:
        return sum(size for _, size, _ in self.seen)


def growing_recording(path: Path, run: str, iterations) -> tuple[object, list[bytes]]:
    """A real recording flushed after each iteration: the recorder and each flush's new bytes."""
    from crossview.recording import RunRecorder

    recorder = RunRecorder(path, run)
    pieces, done = [], 0
    for iteration in iterations:
        recorder.log_scalars(iteration, {"loss/total": 1.0 / (1 + iteration)})
        recorder.flush()
        data = path.read_bytes()
        pieces.append(data[done:])
        done = len(data)
    return recorder, pieces


def read_iterations(path: Path, run: str) -> list[int]:
    import warnings

    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = RrdReader(path)
        assert [e.recording_id for e in reader.recordings()] == [run]
        return sorted(i for chunk in reader.stream() if chunk.entity_path.lstrip("/") == "loss/total"
                      for i in chunk.to_record_batch().column("iteration").to_pylist())


def check_ranges(api, path: str, whole: bytes) -> None:
    """Ranges of the recording as it is now: each the same bytes as the whole body's slice."""
    size = len(whole)
    for start, end in ((0, 9), (size // 3, size // 3 + 700), (size - 50, size - 1)):
        part = api.get(path, headers={"Range": f"bytes={start}-{end}"})
        assert (part.status_code, part.content) == (206, whole[start:end + 1]), (start, end)
        assert part.headers["content-range"] == f"bytes {start}-{end}/{size}"


def test_following_a_growing_recording_writes_bytes_linear_in_its_size(settings, synth_folder, tmp_path):
    """A viewer reads the recording after every chunk of a 30-chunk run: the server wrote
    (re-assembled) the whole file on each read, 30 x its mean size. Now what it writes stays
    within twice the final size, and every answer is the same bytes as before: the chunks, joined."""
    with serve_process(settings, *NO_WORKERS) as url:
        api = client(url)
        rig = loaded_rig(api, synth_folder)
        run = queue_one_run(api, rig["name"])
        worker = HttpWorker(url).claim()
        recorder, pieces = growing_recording(tmp_path / "a.rrd", str(run), range(30))
        writes = CacheWrites(settings)
        sent = b""
        path = f"/api/runs/{run}/recording.rrd"
        for piece in pieces:
            worker.chunk(piece)
            sent += piece
            whole = api.get(path)
            writes.look()
            assert whole.content == sent
        check_ranges(api, path, sent)
        recorder.close()
        rest = (tmp_path / "a.rrd").read_bytes()[len(sent):]
        worker.chunk(rest)
        final = api.get(path)
        writes.look()
        assert final.content == (tmp_path / "a.rrd").read_bytes()
        (tmp_path / "served.rrd").write_bytes(final.content)
        assert read_iterations(tmp_path / "served.rrd", str(run)) == list(range(30))
        assert writes.total <= 2 * len(final.content), (writes.total, len(final.content))


def test_following_a_resumed_run_s_recording_writes_bytes_linear_in_its_size(settings, synth_folder, tmp_path):
    """Attempt 1 was cut off (no footer); attempt 2 grows over 20 chunks, read after each: the
    server re-merged every segment on each read. Now it writes within three times the final
    size, and each answer opens with rerun's reader as one recording with every iteration so far."""
    with serve_process(settings, *NO_WORKERS) as url:
        api = client(url)
        rig = loaded_rig(api, synth_folder)
        run = queue_one_run(api, rig["name"])
        worker = HttpWorker(url).claim()
        _, first = growing_recording(tmp_path / "first.rrd", str(run), range(5))  # never closed
        worker.chunk(b"".join(first))
        worker.release()
        worker.claim()
        assert worker.attempt == 2
        recorder, pieces = growing_recording(tmp_path / "second.rrd", str(run), range(5, 25))
        writes = CacheWrites(settings)
        path = f"/api/runs/{run}/recording.rrd"
        for k, piece in enumerate(pieces):
            worker.chunk(piece)
            whole = api.get(path)
            writes.look()
            if k % 5 == 4:
                (tmp_path / "served.rrd").write_bytes(whole.content)
                assert read_iterations(tmp_path / "served.rrd", str(run)) == list(range(6 + k)), k
                check_ranges(api, path, whole.content)
        recorder.close()
        sent = sum(map(len, pieces))
        worker.chunk((tmp_path / "second.rrd").read_bytes()[sent:])
        final = api.get(path)
        writes.look()
        (tmp_path / "served.rrd").write_bytes(final.content)
        assert read_iterations(tmp_path / "served.rrd", str(run)) == list(range(25))
        check_ranges(api, path, final.content)
        again = api.get(path)
        assert (again.content, again.headers["etag"]) == (final.content, final.headers["etag"])
        writes.look()
        segment = api.get(path, params={"segment": 2})
        assert segment.content == (tmp_path / "second.rrd").read_bytes()
        assert writes.total <= 3 * len(final.content), (writes.total, len(final.content))


# ------------------------------------------------------------------------------ manifests
def entry_rows(db) -> dict[str, int]:
    from crossview.server.store.models import Camera, Image, Mask

    with db.read() as s:
        return {m.__tablename__: s.scalar(select(func.count()).select_from(m)) for m in (Camera, Image, Mask)}


def test_a_manifest_change_stores_rows_for_what_changed_and_every_version_reads_as_written(settings, services,
                                                                                            synth_folder):
    """A rig of 4 cameras x 2 frames with masks, then one change at a time: each stored a copy of
    every camera, image and mask row (19 rows for deleting one mask). Now the rows stored grow by
    what changed; every version still reads exactly as it read when it was the latest."""
    with serve_process(settings, *NO_WORKERS) as url:
        api = client(url)
        rig = loaded_rig(api, synth_folder)
        base = f"/api/rigs/{rig['id']}"
        seen = {}

        def latest() -> dict:
            manifest = api.get(f"{base}/manifest").json()
            seen[manifest["version"]] = manifest
            return manifest

        latest()
        moved = {**rig_json(synth_folder), "cameras": [
            {**c, "t": [c["t"][0] + 0.01, *c["t"][1:]]} if c["name"] == "cam03" else c
            for c in rig_json(synth_folder)["cameras"]]}
        mask = [("files", ("m.png", mask_path(synth_folder, "cam01", 0).read_bytes(), "image/png"))]
        frame = frame_upload(synth_folder, "cam02", 1) | {"data": {"camera": ["cam02"], "frame": ["7"]}}
        steps = [  # (what, the request, the most rows it may add)
            ("delete a mask", lambda: api.delete(f"{base}/masks/cam01/0"), 0),
            ("move the ROI", lambda: api.patch(base, json={"roi": {"min": [-2, -2, 0], "max": [2, 2, 2]}}), 0),
            ("a mask back", lambda: api.post(f"{base}/masks", files=mask,
                                             data={"camera": ["cam01"], "frame": ["0"]}), 1),
            ("a new frame of one camera", lambda: api.post(f"{base}/frames", **frame), 1),
            ("delete a frame", lambda: api.delete(f"{base}/frames/1"), 0),
            ("one camera recalibrated", lambda: api.post(f"{base}/calibration", files=[
                ("files", ("rig.json", json.dumps(moved), "application/json"))]), 1),
        ]
        for what, change, inserted in steps:
            before = entry_rows(services.db)
            reply = change()
            assert reply.status_code in (200, 204), (what, reply.text)
            after = entry_rows(services.db)
            assert sum(after.values()) - sum(before.values()) <= inserted, (what, before, after)
            latest()
        assert sorted(seen) == list(range(rig["manifest"]["version"], rig["manifest"]["version"] + len(steps) + 1))
        for version, manifest in seen.items():
            assert api.get(f"{base}/manifest", params={"version": version}).json() == manifest, version
            assert api.get(f"/api/manifests/{manifest['hash']}").json() == manifest, version


def parsed(value):
    """A JSON column read as text (SQLite) or parsed (Postgres), parsed."""
    return json.loads(value) if isinstance(value, str) else value


def old_schema_rows(connection, manifest_id: int) -> tuple[list, list, list]:
    from sqlalchemy import text

    cams = connection.execute(text('SELECT position, name, width, height, "K", dist, "R", t FROM cameras '
                                   "WHERE manifest_id = :m ORDER BY position"), {"m": manifest_id}).all()
    cams = [(p, n, w, h, parsed(K), parsed(d), parsed(R), parsed(t)) for p, n, w, h, K, d, R, t in cams]
    images = connection.execute(text("SELECT camera, frame, blob_sha256, thumbnail_sha256, width, height FROM images "
                                     "WHERE manifest_id = :m ORDER BY frame, camera"), {"m": manifest_id}).all()
    masks = connection.execute(text("SELECT camera, frame, blob_sha256, pixels, source FROM masks "
                                    "WHERE manifest_id = :m ORDER BY frame, camera"), {"m": manifest_id}).all()
    return cams, [tuple(i) for i in images], [tuple(m) for m in masks]


@pytest.mark.empty_database
def test_the_migration_shares_the_rows_of_existing_manifests_and_reads_them_as_before(database_url, tmp_path):
    """A database of the first schema, whose rig has four versions each with its own copy of every
    row, is migrated: each version reads as before, the rows are stored once per change, and a
    downgrade gives every manifest its copies back."""
    from sqlalchemy import text

    from crossview.server.store.db import downgrade, make_engine, upgrade

    upgrade(database_url, "0001")
    engine = make_engine(database_url)

    def j(parameter: str) -> str:  # a JSON value given as text
        return f"CAST({parameter} AS json)" if engine.dialect.name == "postgresql" else parameter
    json_list = json.dumps
    eye = json_list([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    shas = {k: f"{k:064x}" for k in range(1, 30)}
    now = "2026-12-01 00:00:00"
    # version 1: cam00, cam01 with frames 0, 1 and masks of frame 0; 2: a mask dropped; 3: cam01
    # moved (new calibration); 4: frame 2 of cam00 added.
    versions = {
        1: ({"cam00": 0.0, "cam01": 1.0}, {("cam00", 0): 1, ("cam01", 0): 2, ("cam00", 1): 3, ("cam01", 1): 4},
            {("cam00", 0): 11, ("cam01", 0): 12}),
        2: ({"cam00": 0.0, "cam01": 1.0}, {("cam00", 0): 1, ("cam01", 0): 2, ("cam00", 1): 3, ("cam01", 1): 4},
            {("cam00", 0): 11}),
        3: ({"cam00": 0.0, "cam01": 1.5}, {("cam00", 0): 1, ("cam01", 0): 2, ("cam00", 1): 3, ("cam01", 1): 4},
            {("cam00", 0): 11}),
        4: ({"cam00": 0.0, "cam01": 1.5}, {("cam00", 0): 1, ("cam01", 0): 2, ("cam00", 1): 3, ("cam01", 1): 4,
                                            ("cam00", 2): 5}, {("cam00", 0): 11}),
    }
    with engine.begin() as c:
        for sha in shas.values():
            c.execute(text("INSERT INTO blobs (sha256, size, media_type, created_at) VALUES (:s, 1, 'image/png', :n)"),
                      {"s": sha, "n": now})
        c.execute(text("INSERT INTO rigs (id, name, created_at, updated_at) VALUES (1, 'dome', :n, :n)"), {"n": now})
        for version, (cams, images, masks) in versions.items():
            c.execute(text("INSERT INTO rig_manifests (id, rig_id, version, hash, roi, change, created_at) "
                           "VALUES (:v, 1, :v, :h, NULL, 'c', :n)"), {"v": version, "h": f"{version:064x}", "n": now})
            for position, (name, x) in enumerate(cams.items()):
                c.execute(text('INSERT INTO cameras (manifest_id, position, name, width, height, "K", dist, "R", t) '
                               f"VALUES (:m, :p, :name, 64, 48, {j(':K')}, {j(':d')}, {j(':K')}, {j(':t')})"),
                          {"m": version, "p": position, "name": name, "K": eye, "d": "[]",
                           "t": json_list([x, 0.0, 0.0])})
            for (camera, frame), k in images.items():
                c.execute(text("INSERT INTO images (manifest_id, camera, frame, blob_sha256, thumbnail_sha256, width, "
                               "height) VALUES (:m, :c, :f, :b, :t, 64, 48)"),
                          {"m": version, "c": camera, "f": frame, "b": shas[k], "t": shas[k + 20]})
            for (camera, frame), k in masks.items():
                c.execute(text("INSERT INTO masks (manifest_id, camera, frame, blob_sha256, pixels, source) "
                               "VALUES (:m, :c, :f, :b, 10, 'png')"), {"m": version, "c": camera, "f": frame,
                                                                      "b": shas[k]})
    with engine.connect() as c:
        before = {v: old_schema_rows(c, v) for v in versions}
    engine.dispose()

    upgrade(database_url)
    from crossview.server.store.blobs import BlobStore
    from crossview.server.store.db import Database
    from crossview.server.store.rigs import RigStore

    db = Database(database_url)
    try:
        rigs = RigStore(db, BlobStore(tmp_path / "blobs"))
        for version, (cams, images, masks) in before.items():
            m = rigs.manifest(1, version)
            assert (m.id, m.version, m.hash) == (version, version, f"{version:064x}")
            assert [(k, c.name, c.width, c.height, c.K.tolist(), c.dist.tolist(), c.R.tolist(), c.t.tolist())
                    for k, c in enumerate(m.cameras)] == cams
            assert [(i.camera, i.frame, i.sha256, i.thumbnail_sha256, i.width, i.height) for i in m.images] == images
            assert [(x.camera, x.frame, x.sha256, x.pixels, x.source) for x in m.masks] == masks
        # Stored once per change: 2 + 1 cameras, 5 images, 2 masks (was 8, 17 and 5).
        assert entry_rows(db) == {"cameras": 3, "images": 5, "masks": 2}
    finally:
        db.dispose()

    downgrade(database_url, "0001")
    engine = make_engine(database_url)
    try:
        with engine.connect() as c:
            assert {v: old_schema_rows(c, v) for v in versions} == before
    finally:
        engine.dispose()
    upgrade(database_url)


# ------------------------------------------------------------------------------ check errors
def test_a_failed_check_names_its_frame_and_view_and_keeps_the_traceback_in_the_log(settings, synth_folder):
    """A mask's file is gone from the data folder (a disk fault): the check fails. The client got
    the exception with the server's path and a traceback; now a short message naming the frame
    and the view, and the traceback is in the server's log."""
    with serve_process(settings, *NO_WORKERS) as url:
        api = client(url)
        rig = loaded_rig(api, synth_folder)
        base = f"/api/rigs/{rig['id']}"
        manifest = api.get(f"{base}/manifest").json()
        assert manifest["roi"] is not None  # from the synthetic rig.json: the check can start
        lost = next(m for m in manifest["masks"] if m["camera"] == "cam02" and m["frame"] == 0)
        (Path(settings.data_dir) / "blobs" / lost["sha256"][:2] / lost["sha256"][2:]).unlink()

        def finished():
            reply = api.get(f"{base}/check", params={"frame": 0})
            return reply.json() if reply.status_code == 200 else None

        check = wait_for(finished, 120, "the check to end")
        assert check["state"] == "failed"
        error = check["error"]
        assert "Traceback" not in error and "File \"" not in error and str(settings.data_dir) not in error, error
        assert "\n" not in error and len(error) <= 300, error
        assert "frame 0" in error and "cam02" in error, error
        log = serve_log(settings.data_dir, url)
        assert "Traceback" in log and "FileNotFoundError" in log
