"""Helpers of the worker tests: tiny specs, runs queued on a rig loaded through the API, worker
processes, waiting for runs to end, and reading what the server stored."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from crossview.server.store.runs import NewRun
from crossview.server.store.worker_runs import WorkerRunStore
from tests.support.servers import stop_processes

# A tiny run: 32 px input, 10 iterations (the loss scalars reach the recording every 10th), a
# checkpoint every 2, evaluation and recorded views every 5.
TINY = {"name": "tiny", "rig": "server", "preset": "tiny", "input_size": 32, "iterations": 10,
        "eval_interval": 5, "log_interval": 5, "checkpoint_interval": 2, "record_views": 2,
        "supervised_batch": 2, "triplet_batch": 1, "bootstrap_iterations": 3, "device": "cpu", "seed": 3}


def queue_runs(services, rig: dict, cells: list[tuple[str, list[str]]], spec: dict | None = None,
               comparison_id: int | None = None) -> list[int]:
    """One queued run per (method, labeled cameras) on the rig's latest manifest."""
    manifest = services.rigs.manifest(rig["id"])
    spec = {**TINY, **(spec or {})}
    runs = services.runs.create([NewRun(rig["id"], manifest.id, manifest.hash,
                                        {**spec, "method": m, "labeled_cameras": labeled}, m, labeled,
                                        comparison_id=comparison_id) for m, labeled in cells])
    return [r.id for r in runs]


def wait_for(predicate, timeout: float, what: str, interval: float = 0.1):
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


def wait_until_final(services, run_ids: list[int], timeout: float = 240) -> dict[int, str]:
    def states():
        got = {r: services.runs.get(r).state for r in run_ids}
        return got if all(s in ("succeeded", "failed", "cancelled") for s in got.values()) else None
    return wait_for(states, timeout, f"runs {run_ids} to end")


def store_of(services) -> WorkerRunStore:
    return WorkerRunStore(services.db, services.blobs)


def metric_series(services, run_id: int) -> dict[str, list[tuple[int, float]]]:
    return services.runs.metrics(run_id)


class WorkerProcesses:
    """Real ``crossview worker`` processes (one thread each), logs under ``root``."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.procs: list[tuple[subprocess.Popen, Path]] = []

    def start(self, url: str, *args: str, cache: str = "cache", token: str | None = None,
              threads: int = 1, warm_up: bool = True) -> subprocess.Popen:
        """``warm_up=False`` (``--no-warm-up``) skips the worker's tiny run of its own before its
        first claim (worker/warmup.py: 10-50 s on a loaded machine, each worker). Only for a server
        whose lease no first run's imports can outlast (60 s): the warm-up is what keeps the fault
        tests' 2-3 s leases from lapsing."""
        if not warm_up:
            args = (*args, "--no-warm-up")
        log = self.root / f"worker-{len(self.procs)}.log"
        env = {**os.environ, "CROSSVIEW_TEST_SEED": os.environ.get("CROSSVIEW_TEST_SEED", "")}
        command = [sys.executable, "-m", "crossview.cli", "worker", "--server", url, "--threads", str(threads),
                   "--cache-dir", str(self.root / cache), "--poll-seconds", "0.2", "--upload-seconds", "0.5",
                   "--name", f"test-worker-{len(self.procs)}", "--parent-pid", str(os.getpid()), *args]
        if token:
            command += ["--token", token]
        with open(log, "wb") as out:
            proc = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, env=env)
        self.procs.append((proc, log))
        return proc

    def log(self, proc: subprocess.Popen) -> str:
        return next(log for p, log in self.procs if p is proc).read_text()

    def logs(self) -> str:
        return "\n".join(f"--- {log.name}\n{log.read_text()[-3000:]}" for _, log in self.procs)

    def stop_all(self) -> None:
        stop_processes([proc for proc, _ in self.procs], timeout=30)


def read_recording(services, run_id: int):
    """The run's recording as the server assembles it, opened with rerun's own reader:
    (recording ids, entity paths, segments)."""
    from crossview.server.services.recordings import assemble

    assembled = assemble(services.blobs, services.settings.data_dir / "recordings", run_id,
                         store_of(services).chunks(run_id))
    assert assembled is not None, f"run {run_id} has no recording"
    return (*open_recording(assembled.path), assembled.segments)


def open_recording(path) -> tuple[list[str], set[str]]:
    """(recording ids, entity paths) of a finished .rrd, read with rerun's own reader."""
    import warnings

    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = RrdReader(path)
        ids = [entry.recording_id for entry in reader.recordings()]
        entities = {str(chunk.entity_path).lstrip("/") for chunk in reader.stream()}
        reader.store()  # random access: the file is finished (footer written)
    return ids, entities


def expected_entities(cameras: list[str], method: str, scalars=("loss/total", "loss/labeled", "lr")) -> set[str]:
    """The entities of docs/recordings.md a run of ``method`` must hold (views: any recorded camera)."""
    static = {"rig", "roi"} | {f"rig/{c}" for c in cameras}
    extra = {"loss/cross", "loss/prior"} if method == "cross" else {"loss/prior"} if method == "prior" else set()
    return static | set(scalars) | extra | {"metric/iou", "metric/pixel_acc"}


def view_kinds(entities: set[str]) -> set[str]:
    return {e.split("/")[2] for e in entities if e.startswith("rig/") and e.count("/") == 2}


def assert_series_complete(services, run_id: int, iterations: int) -> dict:
    """Every loss term at every iteration 1..N once (the store's key forbids a duplicate; a gap fails)."""
    series = metric_series(services, run_id)
    for name in ("loss/total", "loss/labeled", "lr"):
        assert [i for i, _ in series[name]] == list(range(1, iterations + 1)), (name, series[name])
    return series
