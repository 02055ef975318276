"""``crossview serve --workers N``: the server starts N local worker processes that train the
queued runs, each with its share of the cores, and stops them with itself."""
from __future__ import annotations

import os
import time

import httpx
import pytest

from crossview.server.cli.local_workers import client_host, threads_per_worker
from tests.server.conftest import serve_process
from tests.server.rigdata import loaded_rig
from tests.worker.service import queue_runs, store_of, wait_for, wait_until_final


def test_threads_per_worker_never_exceed_the_cores():
    assert [threads_per_worker(n, cores=2) for n in (1, 2, 3, 4)] == [2, 1, 1, 1]
    assert [threads_per_worker(n, cores=16) for n in (1, 2, 3, 4, 5)] == [16, 8, 5, 4, 3]
    assert all(threads_per_worker(n, cores=c) * n <= max(c, n) for n in range(1, 9) for c in range(1, 33))
    assert client_host("0.0.0.0") == "127.0.0.1" and client_host("::1") == "[::1]"


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie (exited, not yet reaped by its parent) counts as gone.
    with open(f"/proc/{pid}/stat") as fh:
        return fh.read().split(")")[-1].split()[0] != "Z"


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_serve_with_two_workers_trains_and_stops_them(settings, synth_folder, services):
    from crossview.server.store.models import Worker

    with serve_process(settings, "--workers", "2") as url:
        with httpx.Client(base_url=url, timeout=60) as client:
            rig = loaded_rig(client, synth_folder)
        runs = queue_runs(services, rig, [("no_aug", ["cam00", "cam01"])] * 4)
        assert wait_until_final(services, runs) == {r: "succeeded" for r in runs}
        with services.db.read() as s:
            registered = s.query(Worker.name, Worker.device).all()
        assert sorted(n for n, _ in registered) == ["local-0", "local-1"]
        expected_threads = threads_per_worker(2)
        assert all(d.endswith(f", {expected_threads} threads)") for _, d in registered), registered
        assert len({w for _, _, w, _ in store_of(services).claim_log()}) >= 1
        log = (settings.data_dir.parent / next(p.name for p in settings.data_dir.parent.glob("serve-*.log")))
        line = next(l for l in log.read_text().splitlines() if "local worker(s)" in l)
        pids = [int(p) for p in line.split("pids ")[1].rstrip(")").split()]
        assert len(pids) == 2 and all(alive(p) for p in pids)
    wait_for(lambda: not any(alive(p) for p in pids), 30, "the local workers to stop with the server")
