"""The service's API speed on SQLite and on Postgres (issue "Service", acceptance):

- metric points ingested per second through the HTTP API, in batches of 1,000 points
  (``POST /api/worker/runs/{run}/metrics``, the worker's endpoint; goal >= 50,000/s on SQLite);
- p50 / p99 of ``GET /api/runs`` with 1,000 runs in the store (goal p99 < 50 ms);
- p50 / p99 of ``GET /api/runs/{run}/metrics?max_points=1000`` over a run holding 100,000
  points (goal p99 < 50 ms).

The server is a real ``crossview serve`` process on loopback; this process is its client over
one keep-alive connection. The store is filled through the API where that is what is measured,
and through the stores otherwise (the 999 other runs). Postgres: ``CROSSVIEW_BENCH_POSTGRES_URL``
(an admin URL; a database is created on it), else a throwaway cluster from the machine's
initdb/pg_ctl, as the tests do. Prints the table, writes benchmarks/results/service.json and the
"Service API" section of docs/benchmarks.md.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/service.py [--backends sqlite,postgres] [--requests 300]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

POINTS = 100_000
BATCH = 1_000
NAMES = ("loss/total", "loss/labeled", "loss/cross", "loss/prior", "lr")  # 5 series x 20,000 iterations
RUNS = 1_000
SECTION = "## Service API (benchmarks/service.py)"


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    k = min(len(ordered) - 1, max(0, round(q / 100 * (len(ordered) - 1))))
    return ordered[k]


@contextmanager
def postgres_database():
    from tests.server import postgres

    given = os.environ.get("CROSSVIEW_BENCH_POSTGRES_URL")
    with ExitStack() as stack:
        admin = given or stack.enter_context(postgres.throwaway_cluster())
        yield stack.enter_context(postgres.fresh_database(admin))


def served(data_dir: Path, database_url: str):
    """``crossview serve`` as a process: a context manager that yields its base URL once /api/health answers."""
    from tests.support.servers import serve_process

    # --workers 0: a local worker would claim the benchmark's queued runs and load the machine.
    return serve_process(data_dir, database_url, "--log-level", "warning", "--workers", "0",
                         env={"OMP_NUM_THREADS": "1"}, cwd=REPO, timeout=120, interval=0.2, stop_timeout=30)


def timed_gets(http, path: str, params: dict, n: int) -> list[float]:
    for _ in range(10):  # warm-up: connection, caches, first-query plans
        http.get(path, params=params).raise_for_status()
    times = []
    for _ in range(n):
        start = time.perf_counter()
        reply = http.get(path, params=params)
        times.append(time.perf_counter() - start)
        reply.raise_for_status()
    return times


def bench_backend(backend: str, database_url: str, work: Path, requests: int) -> list[dict]:
    import httpx

    from crossview.train.spec import ExperimentSpec
    from crossview.server.services.container import Services
    from crossview.server.core.settings import Settings
    from crossview.server.store.runs import NewRun

    data_dir = work / "data"
    rows = []
    with served(data_dir, database_url) as url, httpx.Client(base_url=url, timeout=60) as http:
        services = Services.open(Settings(data_dir=data_dir, database_url=database_url))
        try:
            rig = http.post("/api/rigs", json={"name": "bench"}).json()
            manifest = services.rigs.manifest(rig["id"])
            spec = ExperimentSpec(rig=str(rig["id"]), labeled_cameras=["cam00", "cam02"], preset="tiny").model_dump(
                mode="json")
            first = services.runs.create([NewRun(rig["id"], manifest.id, manifest.hash, spec, "cross",
                                                 ["cam00", "cam02"])])[0]
            worker = http.post("/api/worker/register", json={"name": "bench"}).json()["id"]
            claimed = http.post("/api/worker/claim", json={"worker": worker}).json()
            run, attempt = claimed["run"], claimed["attempt"]
            assert run == first.id

            # 1. Ingest: 100 batches of 1,000 points (200 iterations x 5 series each).
            batches = []
            for b in range(POINTS // BATCH):
                its = range(b * BATCH // len(NAMES), (b + 1) * BATCH // len(NAMES))
                batches.append({"worker": worker, "attempt": attempt, "points": [
                    {"name": n, "iteration": i, "value": 1.0 / (1 + i) + 0.01 * k} for i in its
                    for k, n in enumerate(NAMES)]})
            bodies = [json.dumps(b).encode() for b in batches]
            start = time.perf_counter()
            for body in bodies:
                reply = http.post(f"/api/worker/runs/{run}/metrics", content=body,
                                  headers={"content-type": "application/json"})
                reply.raise_for_status()
                assert reply.json()["stored"] == BATCH
            seconds = time.perf_counter() - start
            rows.append({"backend": backend, "measure": "metric points ingested / s (HTTP, batches of 1,000)",
                         "value": POINTS / seconds, "unit": "points/s", "detail": f"{POINTS} points in {seconds:.2f} s",
                         "goal": ">= 50,000 (SQLite)"})

            # 2. GET /api/runs with 1,000 runs in the store.
            services.runs.create([NewRun(rig["id"], manifest.id, manifest.hash, spec, "cross", ["cam00", "cam02"])
                                  for _ in range(RUNS - 1)])
            assert len(services.runs.list(limit=2 * RUNS)) == RUNS
            for params, label in (({}, "GET /api/runs (first page, 100 runs), 1,000 runs stored"),
                                  ({"limit": 1000}, "GET /api/runs?limit=1000 (all 1,000 runs)")):
                times = timed_gets(http, "/api/runs", params, requests)
                rows.append({"backend": backend, "measure": label, "p50_ms": 1000 * percentile(times, 50),
                             "p99_ms": 1000 * percentile(times, 99), "requests": requests,
                             "goal": "p99 < 50 ms" if not params else "(no goal)"})

            # 3. Downsampled metrics of the 100,000-point run.
            body = http.get(f"/api/runs/{run}/metrics", params={"max_points": 1000}).json()
            assert sum(s["count"] for s in body["series"]) == POINTS
            assert all(len(s["iteration"]) <= 1000 for s in body["series"])
            times = timed_gets(http, f"/api/runs/{run}/metrics", {"max_points": 1000}, requests)
            rows.append({"backend": backend, "measure": "GET /api/runs/{run}/metrics?max_points=1000, 100,000 points "
                         "(5 series)", "p50_ms": 1000 * percentile(times, 50), "p99_ms": 1000 * percentile(times, 99),
                         "requests": requests, "goal": "p99 < 50 ms"})
        finally:
            services.close()
    return rows


def format_rows(rows: list[dict]) -> str:
    lines = ["| backend | measure | result | goal |", "|---|---|---|---|"]
    for r in rows:
        if "value" in r:
            result = f"{r['value']:,.0f} {r['unit']} ({r['detail']})"
        else:
            result = f"p50 {r['p50_ms']:.1f} ms, p99 {r['p99_ms']:.1f} ms ({r['requests']} requests)"
        lines.append(f"| {r['backend']} | {r['measure']} | {result} | {r['goal']} |")
    return "\n".join(lines)


def write_section(table: str, meta: dict) -> None:
    doc = REPO / "docs" / "benchmarks.md"
    text = doc.read_text()
    section = (f"{SECTION}\n\n`{meta['command']}` (writes `benchmarks/results/service.json`). A real `crossview "
               "serve` process on loopback, this script its only client over one keep-alive connection; the "
               "ingest goes through the worker's endpoint (`POST /api/worker/runs/{run}/metrics`, 100 batches of "
               "1,000 points: 200 iterations x 5 series), the 999 other runs through the store. Postgres: a "
               "throwaway cluster of the machine's PostgreSQL 15 (initdb/pg_ctl), default settings. "
               f"Machine: {meta['cpus']} CPUs shared with other engineers; load average before / after: "
               f"{meta['load_before']} / {meta['load_after']} (`uptime`). Measured {meta['when']}.\n\n{table}\n")
    if SECTION in text:
        start = text.index(SECTION)
        rest = text[start + len(SECTION):]
        end = rest.find("\n## ")
        text = text[:start] + section + ("" if end < 0 else rest[end:])
    else:
        text = text.rstrip("\n") + "\n\n" + section
    doc.write_text(text)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--backends", default="sqlite,postgres")
    parser.add_argument("--requests", type=int, default=300, help="timed requests per latency measure")
    parser.add_argument("--no-docs", action="store_true", help="do not rewrite docs/benchmarks.md")
    args = parser.parse_args()
    load_before = " ".join(f"{x:.2f}" for x in os.getloadavg())
    rows = []
    for backend in [b.strip() for b in args.backends.split(",") if b.strip()]:
        with tempfile.TemporaryDirectory(prefix=f"bench-{backend}-") as tmp:
            work = Path(tmp)
            if backend == "sqlite":
                rows += bench_backend(backend, f"sqlite:///{work / 'data' / 'crossview.db'}", work, args.requests)
            elif backend == "postgres":
                with postgres_database() as url:
                    rows += bench_backend(backend, url, work, args.requests)
            else:
                raise SystemExit(f"--backends: unknown {backend!r}")
    load_after = " ".join(f"{x:.2f}" for x in os.getloadavg())
    meta = {"command": "OMP_NUM_THREADS=1 .venv/bin/python benchmarks/service.py" +
                       (f" --backends {args.backends}" if args.backends != "sqlite,postgres" else "") +
                       (f" --requests {args.requests}" if args.requests != 300 else ""),
            "cpus": os.cpu_count(), "load_before": load_before, "load_after": load_after,
            "when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "python": platform.python_version()}
    table = format_rows(rows)
    print(table)
    print(f"load average before / after: {load_before} / {load_after}")
    out = REPO / "benchmarks" / "results"
    out.mkdir(exist_ok=True)
    (out / "service.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")
    if not args.no_docs:
        write_section(table, meta)
    return 0


if __name__ == "__main__":
    sys.exit(main())
