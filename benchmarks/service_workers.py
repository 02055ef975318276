"""Workers, measured (issue "Workers"): a script, not a test.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/service_workers.py [--database-url URL] [--iterations 60]
        [--rounds 3] [--latency-runs 10] [--out JSON]

On a synthetic rig (dome, 4 cameras, 2 frames, 64x48) loaded through the API of a real uvicorn
on loopback:

- worker overhead: one ``cross`` run of the tiny preset trained offline (``crossview train``)
  and the same spec through a worker, ``--rounds`` times each, alternating which goes first.
  Both sides do the same work measured the same way: each run is a fresh process (``crossview
  train``, or ``crossview worker --max-runs 1`` started with the run already queued) with the
  same thread settings (one thread: OMP/MKL/NUMBA_NUM_THREADS=1, ``--threads 1``) and the same
  numba cache (a warm-up of each kind first compiles the kernels into numba's on-disk cache,
  which both then load). Compared: each run's own ``wall_seconds``, which both time over the
  same span: from the spec in hand through loading the rig, the prior's bootstrap, the loop,
  its evaluations, recording and checkpoints, to the recording closed; for the worker, with
  every upload it makes inside that span (metric batches, recording chunks, checkpoints, the
  log tail, heartbeats). Goal: median worker / median offline under 5 %. Start-up (interpreter,
  imports; the worker also registers and claims) and what lies outside that span (the worker's
  fetch from its cache before it; its predictions and last uploads after it) are reported apart.
  The fresh workers run with ``--no-warm-up``, so that like ``crossview train`` their first
  training pays the process's one-off costs. The same spec is then run ``--rounds`` + 1 times
  in one process of each kind, a long-lived worker (warmed up before its first claim, as
  ``crossview worker`` does by default) and a process calling ``run_offline`` (what
  ``crossview train`` runs) again and again, their runs interleaved; those after the first are the steady state
  compared (goal: under 5 %), the first runs and the worker's warm-up reported apart.
- queue-to-start latency: a run queued while a warm worker is idle; the time until the worker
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

        from crossview.server.api.app import create_app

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
    from crossview.server.store.runs import NewRun

    manifest = services.rigs.manifest(rig_id)
    return services.runs.create([NewRun(rig_id, manifest.id, manifest.hash,
                                        {**spec, "rig": "server", "method": method, "labeled_cameras": LABELED},
                                        method, LABELED)])[0].id


def final(services, run: int):
    record = services.runs.get(run)
    return record if record.state in ("succeeded", "failed", "cancelled") else None


def offline_once(spec_path: Path, out: Path) -> dict:
    """``crossview train`` in a fresh process: its own wall_seconds and the process's."""
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "crossview.cli", "train", str(spec_path), "--out", str(out), "--quiet"],
                   env={**os.environ, **ONE_THREAD}, check=True, stdout=subprocess.DEVNULL)
    process = time.perf_counter() - started
    result = json.loads((out / "result.json").read_text())
    return {"train_s": result["wall_seconds"], "process_s": process, "startup_s": process - result["wall_seconds"],
            "metrics": result["metrics"]}


WARM_OFFLINE = """
import json, sys
from crossview.train.offline import run_offline
from crossview.train.spec import load_spec
spec = load_spec(sys.argv[1])
for out in sys.stdin:
    run_offline(spec, out.strip(), progress=False)
    result = json.load(open(out.strip() + "/result.json"))
    print(json.dumps({"train_s": result["wall_seconds"], "metrics": result["metrics"]}), flush=True)
"""


class WarmOffline:
    """One process that trains the spec offline (``run_offline``, what ``crossview train`` runs)
    each time it is asked, so its runs after the first are warm, like a long-lived worker's,
    and can be interleaved with the worker's runs."""

    def __init__(self, spec_path: Path):
        self.proc = subprocess.Popen([sys.executable, "-c", WARM_OFFLINE, str(spec_path)], cwd=ROOT,
                                     env={**os.environ, **ONE_THREAD}, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True)

    def run(self, out: Path) -> dict:
        self.proc.stdin.write(f"{out}\n")
        self.proc.stdin.flush()
        while not (line := self.proc.stdout.readline()).startswith("{"):
            if not line:
                raise RuntimeError(f"the offline process exited {self.proc.wait()}")
        return json.loads(line)

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


def worker_command(url: str, cache: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "crossview.cli", "worker", "--server", url, "--threads", "1",
            "--cache-dir", str(cache), "--parent-pid", str(os.getpid()), *extra]


def fresh_worker_once(server, rig_id: int, spec: dict, cache: Path, log: Path) -> dict:
    """The run queued first, then a fresh ``crossview worker --max-runs 1`` that claims it at once."""
    services = server.services
    run = queue(services, rig_id, spec)
    spawned = time.time()
    started = time.perf_counter()
    with open(log, "ab") as out:
        # --no-warm-up: like `crossview train`, the process's first training pays its one-off costs.
        proc = subprocess.run(worker_command(server.url, cache, "--max-runs", "1", "--no-warm-up"),
                              env={**os.environ, **ONE_THREAD},
                              stdout=out, stderr=subprocess.STDOUT, timeout=1800)
    process = time.perf_counter() - started
    assert proc.returncode == 0, f"worker exited {proc.returncode} (log {log})"
    record = final(services, run)
    assert record is not None and record.state == "succeeded", (record and record.error, log)
    r = record.result
    return {"train_s": r["wall_seconds"], "process_s": process,
            "startup_s": record.started_at.timestamp() - spawned,  # interpreter, imports, register, claim
            "fetch_s": r["fetch_seconds"], "finish_s": r["finish_seconds"], "writes_s": r["server_write_seconds"],
            "waited_s": r["upload_wait_seconds"],
            "queued_to_result_s": (record.finished_at - record.created_at).total_seconds(),
            "metrics": r["metrics"]}


def summary(values: list[float]) -> dict:
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "all": values}


def load_average() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--database-url", default=None, help="default: SQLite in a temporary folder")
    parser.add_argument("--iterations", type=int, default=60)
    parser.add_argument("--rounds", type=int, default=3, help="fresh offline and fresh worker runs, each")
    parser.add_argument("--latency-runs", type=int, default=10)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "service_workers.json"))
    args = parser.parse_args()

    import httpx

    from crossview.synth.make import make_scene
    from crossview.server.core.settings import Settings

    load_before = load_average()
    tmp = Path(tempfile.mkdtemp(prefix="bench-workers-"))
    folder = make_scene("dome", cameras=4, frames=2, size=(64, 48), seed=0).write(tmp / "rig")
    spec = {**SPEC, "iterations": args.iterations}
    settings = Settings(data_dir=tmp / "data", database_url=args.database_url or f"sqlite:///{tmp / 'db.sqlite'}",
                        lease_seconds=30)
    spec_path = tmp / "spec.json"
    spec_path.write_text(json.dumps({**spec, "rig": str(folder), "method": "cross", "labeled_cameras": LABELED}))
    cache = tmp / "cache"
    log_path = tmp / "worker.log"

    rows = {}
    with Server(settings) as server:
        services = server.services
        pushed = subprocess.run([sys.executable, "-m", "crossview.cli", "push", str(folder), "--server", server.url],
                                capture_output=True, text=True, check=True)
        rig_id = int(pushed.stdout.split()[-1])

        # Warm-up of each kind: numba compiles its kernels into its on-disk cache (if they are
        # not there yet), the worker fetches the rig into its blob cache. Not measured.
        offline_once(spec_path, tmp / "offline-warmup")
        fresh_worker_once(server, rig_id, {**spec, "iterations": 2}, cache, log_path)

        offline, fresh = [], []
        for round_ in range(args.rounds):
            sides = [("offline", lambda: offline.append(offline_once(spec_path, tmp / f"offline-{round_}"))),
                     ("worker", lambda: fresh.append(fresh_worker_once(server, rig_id, spec, cache, log_path)))]
            for _, side in (sides if round_ % 2 == 0 else sides[::-1]):
                side()
        o_train = summary([r["train_s"] for r in offline])
        w_train = summary([r["train_s"] for r in fresh])
        rows["overhead"] = {
            "rounds": args.rounds,
            "offline_train_s": o_train, "worker_train_s": w_train,
            "overhead_pct": 100 * (w_train["median"] / o_train["median"] - 1),
            "paired_overhead_pct": summary([100 * (w["train_s"] / o["train_s"] - 1) for o, w in zip(offline, fresh)]),
            "offline_startup_s": summary([r["startup_s"] for r in offline]),
            "offline_process_s": summary([r["process_s"] for r in offline]),
            "worker_startup_s": summary([r["startup_s"] for r in fresh]),
            "worker_fetch_s": summary([r["fetch_s"] for r in fresh]),
            "worker_finish_s": summary([r["finish_s"] for r in fresh]),
            "worker_writes_s": summary([r["writes_s"] for r in fresh]),
            "worker_waited_s": summary([r["waited_s"] for r in fresh]),
            "worker_queued_to_result_s": summary([r["queued_to_result_s"] for r in fresh]),
            "worker_process_s": summary([r["process_s"] for r in fresh]),
            "same_metrics": all(r["metrics"] == offline[0]["metrics"] for r in offline + fresh),
        }

        # Steady state: a long-lived worker, as a service runs them (it warms up before its first
        # claim), and one offline process asked for run after run; their runs interleaved.
        warm_process = WarmOffline(spec_path)
        warm_offline = [warm_process.run(tmp / "offline-warm-0")]
        log = open(log_path, "ab")
        first = queue(services, rig_id, spec)
        spawned = time.time()
        worker = subprocess.Popen(worker_command(server.url, cache), env={**os.environ, **ONE_THREAD},
                                  stdout=log, stderr=subprocess.STDOUT)
        try:
            warm_runs = []

            def worker_run(run: int | None = None) -> None:
                run = run or queue(services, rig_id, spec)
                record = wait(lambda: final(services, run), interval=0.2)
                assert record.state == "succeeded", record.error
                warm_runs.append({"train_s": record.result["wall_seconds"], "metrics": record.result["metrics"],
                                  "writes_s": record.result["server_write_seconds"],
                                  "waited_s": record.result["upload_wait_seconds"], "started_at": record.started_at})

            worker_run(first)
            warm_startup = warm_runs[0]["started_at"].timestamp() - spawned
            for round_ in range(1, args.rounds + 1):
                sides = [lambda: warm_offline.append(warm_process.run(tmp / f"offline-warm-{round_}")), worker_run]
                for side in (sides if round_ % 2 else sides[::-1]):
                    side()
            warm_process.close()
            # The first run of each process paid its first-use costs (below); the others are the
            # steady state of a long-lived worker, and of a process that trains run after run.
            ow, ww = [r["train_s"] for r in warm_offline], [r["train_s"] for r in warm_runs]
            rows["warm"] = {"offline_train_s": summary(ow[1:]), "worker_train_s": summary(ww[1:]),
                            "worker_writes_s": summary([r["writes_s"] for r in warm_runs[1:]]),
                            "worker_waited_s": summary([r["waited_s"] for r in warm_runs[1:]]),
                            "worker_startup_with_warm_up_s": warm_startup,
                            "overhead_pct": 100 * (statistics.median(ww[1:]) / statistics.median(ow[1:]) - 1),
                            "first_run_offline_s": ow[0], "first_run_worker_s": ww[0],
                            "same_metrics": all(r["metrics"] == offline[0]["metrics"] for r in warm_offline + warm_runs)}

            latencies = []
            for _ in range(args.latency_runs):
                time.sleep(0.3)  # the worker is idle, between two polls somewhere
                run = queue(services, rig_id, {**spec, "iterations": 1, "record_views": 0}, method="no_aug")
                record = wait(lambda: final(services, run))
                latencies.append((record.started_at - record.created_at).total_seconds())
            rows["queue_to_start"] = {"runs": len(latencies), **summary(latencies)}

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
                    assert services.runs.get(long_run).state == "cancelled"
            rows["cancel"] = {"runs": len(cancels), **summary(cancels), "heartbeat_s": settings.lease_seconds / 3}
        finally:
            worker.terminate()
            worker.wait(timeout=60)
            log.close()

    o, w, q, c = rows["overhead"], rows["warm"], rows["queue_to_start"], rows["cancel"]
    backend = settings.resolved_database_url.split(":")[0]
    load_after = load_average()

    def spread(row: dict, digits: int = 2) -> str:
        return f"{row['median']:.{digits}f} s ({row['min']:.{digits}f}-{row['max']:.{digits}f})"

    print(f"workers on {backend}, {os.cpu_count()} cores, cross run of {args.iterations} iterations (tiny, 64 px), "
          f"one thread; {o['rounds']} fresh processes of each side, median (min-max); load average "
          f"{' '.join(map(str, load_before))} before, {' '.join(map(str, load_after))} after")
    print("| measure | value | goal |\n|---|---|---|")
    print(f"| train, offline (`crossview train`, fresh process) | {spread(o['offline_train_s'])} | |")
    print(f"| train, through a fresh worker (`crossview worker --max-runs 1`) | {spread(o['worker_train_s'])} | |")
    print(f"| worker overhead, fresh processes (medians) | {o['overhead_pct']:+.1f} % | < 5 % |")
    p = o["paired_overhead_pct"]
    print(f"| worker overhead, per round | {p['median']:+.1f} % ({p['min']:+.1f} to {p['max']:+.1f}) | |")
    print(f"| train, offline, warm process (runs 2-{len(w['offline_train_s']['all']) + 1} of one process) | "
          f"{spread(w['offline_train_s'])} | |")
    print(f"| train, warm worker (runs 2-{len(w['worker_train_s']['all']) + 1} of one worker) | "
          f"{spread(w['worker_train_s'])} | |")
    print(f"| worker overhead, warm (medians) | {w['overhead_pct']:+.1f} % | < 5 % |")
    print(f"| during the worker's train: its writes took (upload thread), warm / fresh | "
          f"{spread(w['worker_writes_s'], 3)} / {spread(o['worker_writes_s'], 3)} | |")
    print(f"| during the worker's train: training waited on writes, warm / fresh | "
          f"{spread(w['worker_waited_s'], 3)} / {spread(o['worker_waited_s'], 3)} | |")
    print(f"| first run of a process: offline / worker (warmed up before its claim) | "
          f"{w['first_run_offline_s']:.2f} s / {w['first_run_worker_s']:.2f} s | |")
    print(f"| worker spawn to first claim, with its warm-up / without (fresh rows) | "
          f"{w['worker_startup_with_warm_up_s']:.2f} s / {o['worker_startup_s']['median']:.2f} s | |")
    print(f"| start-up: offline process beyond its train / worker spawn to claim | {spread(o['offline_startup_s'])} / "
          f"{spread(o['worker_startup_s'])} | |")
    print(f"| worker outside train: fetch (blob cache warm) / predictions and last uploads | "
          f"{spread(o['worker_fetch_s'], 3)} / {spread(o['worker_finish_s'])} | |")
    print(f"| whole: offline process / fresh worker queued to result | {spread(o['offline_process_s'])} / "
          f"{spread(o['worker_queued_to_result_s'])} | |")
    print(f"| same final metrics, every run | {o['same_metrics'] and w['same_metrics']} | True |")
    print(f"| queue to start (warm idle worker), median / max of {q['runs']} | {q['median']:.3f} s / {q['max']:.3f} s "
          f"| < 1 s |")
    print(f"| cancel to the next run starting, median / max of {c['runs']} | {c['median']:.2f} s / "
          f"{c['max']:.2f} s | heartbeat {c['heartbeat_s']:.0f} s |")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"backend": backend, "iterations": args.iterations, "cores": os.cpu_count(),
                                          "load_average_before": load_before, "load_average_after": load_after,
                                          "measured_at": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                                          **rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
