"""Workers, measured (issue "Workers"): a script, not a test.

    .venv/bin/python benchmarks/service_workers.py [--database-url URL] [--iterations 60] [--out JSON]

On a synthetic rig (dome, 4 cameras, 2 frames, 64x48) loaded through the API of a real uvicorn
on loopback, with one real ``crossview worker`` process (one thread) waiting:

- worker overhead: one ``cross`` run of the tiny preset trained offline (``crossview train``,
  one thread) and the same spec through the worker. Compared: the loop's own wall time
  (``wall_seconds`` of each result: data loading, priors, training, evaluation, recording,
  checkpoints and, for the worker, its uploads) and the wall time from the run being queued to
  its result being stored. Goal: under 5 %.
- queue-to-start latency: a run queued while the worker is idle; the time until the worker
  claimed it (the run's ``started_at`` minus its ``created_at``, both stamped by the server).
  Goal: under 1 s.
- cancel latency: a long run cancelled while it trains; the time from the cancel request to
  the worker starting the next queued run (so: noticing the cancel, stopping between two
  iterations, and claiming again).

Prints a table and writes JSON (default benchmarks/results/service_workers.json).
"""
from __future__ import annotations

import argparse
import json
import os
import random
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SPEC = {"name": "bench", "preset": "tiny", "input_size": 64, "eval_interval": 20, "log_interval": 20,
        "checkpoint_interval": 20, "record_views": 2, "supervised_batch": 2, "triplet_batch": 1,
        "bootstrap_iterations": 10, "device": "cpu", "seed": 0}
LABELED = ["cam00", "cam01"]
ONE_THREAD = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}


class Server:
    """The app on a loopback port, served by uvicorn from a thread."""

    def __init__(self, settings):
        import uvicorn

        from server.app import create_app

        self.app = create_app(settings)
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.url = f"http://127.0.0.1:{self.sock.getsockname()[1]}"
        self.server = uvicorn.Server(uvicorn.Config(self.app, log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True)

    def __enter__(self):
        self.thread.start()
        while not self.server.started:
            time.sleep(0.01)
        return self

    def __exit__(self, *exc):
        self.server.should_exit = True
        self.thread.join(timeout=30)

    @property
    def services(self):
        return self.app.state.services


def wait(predicate, timeout: float = 600, interval: float = 0.01):
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        if time.monotonic() > deadline:
            raise TimeoutError("benchmark step did not finish")
        time.sleep(interval)
    return value


def queue(services, rig_id: int, spec: dict, method: str = "cross") -> int:
    from server.stores.runs import NewRun

    manifest = services.rigs.manifest(rig_id)
    return services.runs.create([NewRun(rig_id, manifest.id, manifest.hash,
                                        {**spec, "rig": "server", "method": method, "labeled_cameras": LABELED},
                                        method, LABELED)])[0].id


def final(services, run: int):
    record = services.runs.get(run)
    return record if record.state in ("succeeded", "failed", "cancelled") else None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--database-url", default=None, help="default: SQLite in a temporary folder")
    parser.add_argument("--iterations", type=int, default=60)
    parser.add_argument("--latency-runs", type=int, default=10)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "service_workers.json"))
    args = parser.parse_args()

    import httpx

    from crossview.synth.make import make_scene
    from server.settings import Settings

    tmp = Path(tempfile.mkdtemp(prefix="bench-workers-"))
    folder = make_scene("dome", cameras=4, frames=2, size=(64, 48), seed=0).write(tmp / "rig")
    spec = {**SPEC, "iterations": args.iterations}
    settings = Settings(data_dir=tmp / "data", database_url=args.database_url or f"sqlite:///{tmp / 'db.sqlite'}",
                        lease_seconds=30)

    # Offline first, on one thread.
    (tmp / "spec.json").write_text(json.dumps({**spec, "rig": str(folder), "method": "cross",
                                               "labeled_cameras": LABELED}))
    # Twice: the first process compiles numba's kernels into its cache, as the worker's warm-up run does.
    for out in ("offline-warmup", "offline"):
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "crossview.cli", "train", str(tmp / "spec.json"), "--out",
                        str(tmp / out), "--quiet"], env={**os.environ, **ONE_THREAD}, check=True,
                       stdout=subprocess.DEVNULL)
        offline_process = time.perf_counter() - started
    offline = json.loads((tmp / "offline" / "result.json").read_text())

    rows = {}
    with Server(settings) as server:
        services = server.services
        pushed = subprocess.run([sys.executable, "-m", "crossview.cli", "push", str(folder), "--server", server.url],
                                capture_output=True, text=True, check=True)
        rig_id = int(pushed.stdout.split()[-1])
        log = open(tmp / "worker.log", "wb")
        worker = subprocess.Popen([sys.executable, "-m", "crossview.cli", "worker", "--server", server.url,
                                   "--threads", "1", "--cache-dir", str(tmp / "cache"), "--parent-pid", str(os.getpid())],
                                  stdout=log, stderr=subprocess.STDOUT)
        try:
            # Warm up: the worker registers, fetches the rig into its cache, compiles what numba compiles.
            warm = queue(services, rig_id, {**spec, "iterations": 2})
            wait(lambda: final(services, warm), interval=0.05)

            run = queue(services, rig_id, spec)
            record = wait(lambda: final(services, run))
            assert record.state == "succeeded", record.error
            through_worker = (record.finished_at - record.created_at).total_seconds()
            rows["overhead"] = {
                "offline_loop_s": offline["wall_seconds"], "worker_loop_s": record.result["wall_seconds"],
                "loop_overhead_pct": 100 * (record.result["wall_seconds"] / offline["wall_seconds"] - 1),
                "offline_process_s": offline_process, "queued_to_result_s": through_worker,
                "same_metrics": record.result["metrics"] == offline["metrics"],
            }

            latencies = []
            for _ in range(args.latency_runs):
                time.sleep(0.3)  # the worker is idle, between two polls somewhere
                run = queue(services, rig_id, {**spec, "iterations": 1, "record_views": 0}, method="no_aug")
                record = wait(lambda: final(services, run))
                latencies.append((record.started_at - record.created_at).total_seconds())
            rows["queue_to_start"] = {"runs": len(latencies), "median_s": statistics.median(latencies),
                                      "max_s": max(latencies)}

            cancels = []
            pause = random.Random(0)
            with httpx.Client(base_url=server.url, timeout=30) as http:
                for _ in range(3):
                    long_run = queue(services, rig_id, {**spec, "iterations": 100000, "eval_interval": 100000,
                                                        "log_interval": 100000, "checkpoint_interval": 100000},
                                     method="no_aug")
                    next_run = queue(services, rig_id, {**spec, "iterations": 1, "record_views": 0}, method="no_aug")
                    wait(lambda: len(services.runs.metrics(long_run, ["loss/total"]).get("loss/total", [])) >= 5)
                    # Points arrive in batches every 2 s: cancel at a drawn moment between two
                    # batches, not right after one (when the batch's log upload would see it at once).
                    time.sleep(pause.uniform(0.0, 2.0))
                    cancelled_at = time.perf_counter()
                    assert http.post(f"/api/runs/{long_run}/cancel").status_code == 200
                    wait(lambda: services.runs.get(next_run).started_at is not None)
                    cancels.append(time.perf_counter() - cancelled_at)
                    wait(lambda: final(services, next_run))
            rows["cancel"] = {"runs": len(cancels), "median_s": statistics.median(cancels), "max_s": max(cancels),
                              "heartbeat_s": settings.lease_seconds / 3}
        finally:
            worker.terminate()
            worker.wait(timeout=60)
            log.close()

    o, q, c = rows["overhead"], rows["queue_to_start"], rows["cancel"]
    backend = settings.resolved_database_url.split(":")[0]
    print(f"workers on {backend}, {os.cpu_count()} cores, cross run of {args.iterations} iterations (tiny, 64 px)")
    print(f"| measure | value | goal |\n|---|---|---|")
    print(f"| loop wall, offline (crossview train, 1 thread) | {o['offline_loop_s']:.2f} s | |")
    print(f"| loop wall, through the worker (1 thread) | {o['worker_loop_s']:.2f} s | |")
    print(f"| worker overhead on the loop | {o['loop_overhead_pct']:+.1f} % | < 5 % |")
    print(f"| queued to result stored (worker) / offline process | {o['queued_to_result_s']:.2f} s / "
          f"{o['offline_process_s']:.2f} s | |")
    print(f"| same final metrics | {o['same_metrics']} | True |")
    print(f"| queue to start, median / max of {q['runs']} | {q['median_s']:.3f} s / {q['max_s']:.3f} s | < 1 s |")
    print(f"| cancel to the next run starting, median / max of {c['runs']} | {c['median_s']:.2f} s / "
          f"{c['max_s']:.2f} s | heartbeat {c['heartbeat_s']:.0f} s |")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"backend": backend, "iterations": args.iterations, **rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
