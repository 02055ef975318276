"""A pytest plugin that says where the suite's CPU time goes: ``-p tests.support.cpu_report``.

The suite is bound by CPU on a 2-core machine (3868 s of user CPU for 2805 s of wall with two
pytest workers, docs/benchmarks.md), so ``--durations`` (wall, inflated by whatever else runs)
does not say which tests to make cheaper. This records, per test (setup, call and teardown), the
CPU seconds of the pytest process and of the child processes reaped meanwhile: servers, workers,
Slurm jobs, pip. A process a module fixture started is reaped, and counted, at the teardown of
the module's last test; the session's Chromium and a Postgres cluster are not counted.

At the end each pytest process (each xdist worker) writes ``<CROSSVIEW_CPU_REPORT>.<worker>.tsv``
(test id, wall s, own CPU s, children's CPU s); ``python -m tests.support.cpu_report PREFIX``
sums them by file and prints the largest.
"""
from __future__ import annotations

import os
import resource
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest

_rows: list[tuple[str, float, float, float]] = []


def _cpu(who: int) -> float:
    usage = resource.getrusage(who)
    return usage.ru_utime + usage.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    wall, own, children = time.monotonic(), _cpu(resource.RUSAGE_SELF), _cpu(resource.RUSAGE_CHILDREN)
    yield
    _rows.append((item.nodeid, time.monotonic() - wall, _cpu(resource.RUSAGE_SELF) - own,
                  _cpu(resource.RUSAGE_CHILDREN) - children))


def pytest_sessionfinish(session):
    prefix = os.environ.get("CROSSVIEW_CPU_REPORT")
    if not prefix or not _rows:
        return
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    path = Path(f"{prefix}.{worker}.tsv")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{test}\t{wall:.2f}\t{own:.2f}\t{kids:.2f}\n" for test, wall, own, kids in _rows))


def summary(prefix: str, top: int = 40) -> str:
    by_file: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0, 0.0, 0])
    for path in sorted(Path(prefix).parent.glob(Path(prefix).name + ".*.tsv")):
        for line in path.read_text().splitlines():
            test, wall, own, kids = line.split("\t")
            sums = by_file[test.split("::")[0]]
            sums[0] += float(wall)
            sums[1] += float(own)
            sums[2] += float(kids)
            sums[3] += 1
    rows = sorted(by_file.items(), key=lambda kv: -(kv[1][1] + kv[1][2]))
    total = [sum(v[i] for _, v in rows) for i in range(3)]
    lines = [f"{'file':60} {'tests':>5} {'wall s':>8} {'own CPU s':>9} {'children s':>10}"]
    lines += [f"{name:60} {n:5d} {wall:8.1f} {own:9.1f} {kids:10.1f}" for name, (wall, own, kids, n) in rows[:top]]
    lines.append(f"{'all ' + str(len(rows)) + ' files':60} {'':5} {total[0]:8.1f} {total[1]:9.1f} {total[2]:10.1f}")
    return "\n".join(lines)


if __name__ == "__main__":
    print(summary(sys.argv[1]))
