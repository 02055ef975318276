"""Wall time of `crossview --help` and `crossview check --help`: median of 5 runs each.

    .venv/bin/python benchmarks/cli/startup.py [--runs 5]

Each run is a fresh process of the installed console script (`.venv/bin/crossview`, or
`python -m crossview` where there is none), so it includes the interpreter's start and building
the parser of every subcommand. The acceptance is a median under 0.5 s: help must not load torch
(tests/crossview/test_cli.py checks that no heavy module is imported). Writes
benchmarks/results/cli_startup.json.
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
LIMIT_S = 0.5


def command() -> list[str]:
    script = Path(sys.executable).with_name("crossview")
    if script.exists():
        return [str(script)]
    found = shutil.which("crossview")
    return [found] if found else [sys.executable, "-m", "crossview"]


def wall_times(args: list[str], runs: int) -> list[float]:
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        subprocess.run(args, check=True, stdout=subprocess.DEVNULL, cwd=REPO)
        times.append(time.perf_counter() - start)
    return times


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()
    base = command()
    rows = []
    for extra in (["--help"], ["check", "--help"]):
        times = wall_times(base + extra, args.runs)
        rows.append({"command": "crossview " + " ".join(extra), "median_s": statistics.median(times),
                     "min_s": min(times), "max_s": max(times), "runs": args.runs})
    print(f"{'command':<24}  {'median s':>8}  {'min s':>6}  {'max s':>6}")
    for r in rows:
        print(f"{r['command']:<24}  {r['median_s']:>8.3f}  {r['min_s']:>6.3f}  {r['max_s']:>6.3f}")
    passed = all(r["median_s"] < LIMIT_S for r in rows)
    print(f"every median < {LIMIT_S} s: {'PASS' if passed else 'FAIL'}")
    out = REPO / "benchmarks" / "results" / "cli_startup.json"
    out.write_text(json.dumps({"runner": base, "limit_s": LIMIT_S, "passed": passed, "rows": rows}, indent=1) + "\n")
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
