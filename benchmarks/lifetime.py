"""What a long-lived store costs as it grows (issue 20, point 8; docs/security/lifetime.md):

- a growing recording read after every chunk (``server/services/recordings.py``): seconds per
  read and bytes written to the recording cache, for one segment and for a run resumed once
  (its first segment cut off without a footer);
- one manifest change (a mask deleted) on rigs of growing size (``server/store/rigs.py``):
  seconds and rows inserted;
- one pass of the blob collector (``server/store/blob_gc.py``) over a folder of N blobs that a
  committed row names (nothing to collect): seconds.

In-process, on SQLite in a temporary folder (the tests count the same things against real
servers on both backends: tests/security/test_lifetime.py). Prints the tables and writes
benchmarks/results/lifetime.json.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/lifetime.py [--chunks 200] [--sizes 10x10,20x50,40x100] [--blobs 1000,10000]
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def cache_bytes(folder: Path, seen: set) -> int:
    """Bytes of the files in ``folder`` not seen before (by inode, size, mtime): what was written."""
    new = 0
    for path in folder.rglob("*"):
        try:
            st = path.stat()
        except FileNotFoundError:
            continue
        key = (st.st_ino, st.st_size, st.st_mtime_ns)
        if path.is_file() and key not in seen:
            seen.add(key)
            new += st.st_size
    return new


def recording_pieces(folder: Path, run: str, iterations) -> tuple[object, list[bytes]]:
    from crossview.recording import RunRecorder

    recorder = RunRecorder(folder / f"{run}-{iterations.start}.rrd", run)
    pieces, done = [], 0
    for iteration in iterations:
        recorder.log_scalars(iteration, {"loss/total": 1.0 / (1 + iteration), "lr": 0.01})
        recorder.flush()
        data = recorder.path.read_bytes()
        pieces.append(data[done:])
        done = len(data)
    return recorder, pieces


def bench_recording(chunks: int, resumed: bool) -> dict:
    from crossview.server.services.recordings import served
    from crossview.server.store.blobs import BlobStore
    from crossview.server.store.worker_runs import ChunkRef

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        blobs, cache = BlobStore(tmp / "blobs"), tmp / "recordings"
        refs: list[ChunkRef] = []

        def add(segment: int, offset: int, data: bytes) -> None:
            staged = blobs.stage_bytes(data, "application/octet-stream")
            with blobs.publishing([staged]):
                pass
            refs.append(ChunkRef(segment, offset, len(data), staged.sha256))

        segment = 1
        if resumed:
            _, first = recording_pieces(tmp, "1", range(0, 10))  # never closed
            add(1, 0, b"".join(first))
            segment = 2
        recorder, pieces = recording_pieces(tmp, "1", range(10, 10 + chunks))
        seen: set = set()
        written, seconds, offset = 0, [], 0
        for piece in pieces:
            add(segment, offset, piece)
            offset += len(piece)
            start = time.perf_counter()
            recording = served(blobs, cache, 1, list(refs))
            size = sum(len(b) for b in recording.read(0, recording.size - 1))
            seconds.append(time.perf_counter() - start)
            written += cache_bytes(cache, seen)
        recorder.close()
        add(segment, offset, recorder.path.read_bytes()[offset:])
        start = time.perf_counter()
        recording = served(blobs, cache, 1, list(refs))
        size = sum(len(b) for b in recording.read(0, recording.size - 1))
        final_seconds = time.perf_counter() - start
        written += cache_bytes(cache, seen)
    return {"chunks": chunks, "resumed": resumed, "final_size": size, "written": written,
            "written_per_final_byte": written / size, "first_read_s": seconds[0], "last_read_s": seconds[-1],
            "closing_read_s": final_seconds}


def fake_blobs(services, count: int, tag: str) -> list[str]:
    from crossview.server.store.blobs import StagedBlob
    from crossview.server.store.common import record_blobs

    shas = [f"{tag}{k:0{64 - len(tag)}x}" for k in range(count)]
    with services.db.write() as s:
        record_blobs(s, [StagedBlob(sha, 1, "image/png", None) for sha in shas])
    return shas


def bench_manifest(cameras: int, frames: int) -> dict:
    import numpy as np
    from sqlalchemy import func, select

    from crossview.geometry import Camera
    from crossview.server.core.domain import ImageEntry, MaskEntry
    from crossview.server.core.settings import Settings
    from crossview.server.services.container import Services
    from crossview.server.store.models import Camera as CameraRow, Image, Mask
    from crossview.server.store.rigs import ManifestChange

    with tempfile.TemporaryDirectory() as tmp:
        services = Services.open(Settings(data_dir=Path(tmp) / "data"))
        try:
            images = fake_blobs(services, cameras * frames, "a")
            masks = fake_blobs(services, cameras * frames, "b")
            cams = [Camera(name=f"cam{k:03d}", K=np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]]), R=np.eye(3),
                           t=np.array([0.0, 0.0, 5.0 + k]), width=64, height=48) for k in range(cameras)]
            rig = services.rigs.create("bench")
            pairs = [(c.name, f) for f in range(frames) for c in cams]
            services.rigs.commit(rig.id, 1, ManifestChange(
                "loaded", cameras=cams,
                set_images=[ImageEntry(c, f, images[k], images[k], 64, 48) for k, (c, f) in enumerate(pairs)],
                set_masks=[MaskEntry(c, f, masks[k], 10, "png") for k, (c, f) in enumerate(pairs)]))

            def rows() -> int:
                with services.db.read() as s:
                    return sum(s.scalar(select(func.count()).select_from(m)) for m in (CameraRow, Image, Mask))

            before = rows()
            start = time.perf_counter()
            services.rigs.commit(rig.id, 2, ManifestChange("a mask deleted", drop_masks=[pairs[0]]))
            seconds = time.perf_counter() - start
            inserted = rows() - before
        finally:
            services.close()
    return {"cameras": cameras, "frames": frames, "entries": 2 * cameras * frames + cameras,
            "change_s": seconds, "rows_inserted": inserted}


def bench_collector(count: int) -> dict:
    import numpy as np

    from crossview.geometry import Camera
    from crossview.server.core.domain import ImageEntry
    from crossview.server.core.settings import Settings
    from crossview.server.services.container import Services
    from crossview.server.store.blob_gc import BlobCollector
    from crossview.server.store.rigs import ManifestChange

    with tempfile.TemporaryDirectory() as tmp:
        services = Services.open(Settings(data_dir=Path(tmp) / "data"))
        try:
            staged = [services.blobs.stage_bytes(f"blob {k}".encode(), "image/png") for k in range(count)]
            with services.blobs.publishing(staged):
                pass
            from crossview.server.store.common import record_blobs

            with services.db.write() as s:
                record_blobs(s, staged)
            camera = Camera(name="cam", K=np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]]), R=np.eye(3),
                            t=np.zeros(3), width=64, height=48)
            rig = services.rigs.create("bench")
            services.rigs.commit(rig.id, 1, ManifestChange("loaded", cameras=[camera], set_images=[
                ImageEntry("cam", k, b.sha256, b.sha256, 64, 48) for k, b in enumerate(staged)]))
            collector = BlobCollector(services.db, services.blobs, grace_seconds=1e-6)
            time.sleep(0.01)
            start = time.perf_counter()
            collected = collector.collect()
            seconds = time.perf_counter() - start
        finally:
            services.close()
    return {"blobs": count, "pass_s": seconds, "removed": len(collected.removed)}


def table(rows: list[dict], columns: list[str]) -> str:
    def cell(v):
        return f"{v:.4f}" if isinstance(v, float) else str(v)
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(r[c]) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--chunks", type=int, default=200)
    parser.add_argument("--sizes", default="10x10,20x50,40x100", help="cameras x frames of the rigs")
    parser.add_argument("--blobs", default="1000,10000")
    parser.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "lifetime.json"))
    args = parser.parse_args()
    recordings = [bench_recording(args.chunks, resumed) for resumed in (False, True)]
    manifests = [bench_manifest(*map(int, size.split("x"))) for size in args.sizes.split(",")]
    collector = [bench_collector(int(n)) for n in args.blobs.split(",")]
    print("recording read after every chunk\n" + table(recordings, ["chunks", "resumed", "final_size", "written",
                                                                     "written_per_final_byte", "first_read_s",
                                                                     "last_read_s", "closing_read_s"]))
    print("\none manifest change (a mask deleted)\n" + table(manifests, ["cameras", "frames", "entries", "change_s",
                                                                         "rows_inserted"]))
    print("\none collector pass, nothing to collect\n" + table(collector, ["blobs", "pass_s", "removed"]))
    out = {"machine": platform.platform(), "python": platform.python_version(),
           "recordings": recordings, "manifests": manifests, "collector": collector}
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
