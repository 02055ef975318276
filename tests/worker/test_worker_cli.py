"""``crossview worker``'s batch-scheduler flags as real processes: ``--max-runs`` and
``--idle-exit`` bounded (a usage error, exit 2, naming the flag, before anything is contacted;
parsed in this process),
``--token-file`` read, an idle worker ending by itself, and SIGTERM on an idle worker."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.server.conftest import serve_process
from tests.server.rigdata import loaded_rig
from tests.support.servers import free_port
from tests.worker.service import queue_runs, wait_for


IDLE_EXIT_WALL = 2.0  # seconds from SIGTERM to an idle worker's exit
IDLE_STOP_SECONDS = 10.0  # from a run's end to --idle-exit 1's stop (1 s of empty queue, a few polls)
IDLE_EXIT_CPU_SHARE = 0.5  # of the CPU seconds the same exit takes without gc.freeze


def cpu_seconds(pid: int) -> float:
    """The user and system CPU time process ``pid`` has used so far (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def logged_at(log: str, text: str) -> float:
    """The time (seconds, from the log line's own timestamp) of the first line of ``log`` holding
    ``text``; the worker's lines start ``2026-12-21 18:46:12,907 crossview.worker INFO``."""
    from datetime import datetime

    line = next(line for line in log.splitlines() if text in line)
    return datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()


def worker_cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "crossview.cli", "worker", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("flag,value,why", [
    ("--max-runs", "0", "must be at least 1, got 0"),
    ("--max-runs", "-3", "must be at least 1, got -3"),
    ("--max-runs", "1000001", "must be at most 1000000, got 1000001"),
    ("--max-runs", "two", "expected a whole number, got 'two'"),
    ("--idle-exit", "-1", "must be in [0, 604800] seconds, got '-1'"),
    ("--idle-exit", "nan", "must be in [0, 604800] seconds, got 'nan'"),
    ("--idle-exit", "inf", "must be in [0, 604800] seconds, got 'inf'"),
    ("--idle-exit", "604801", "must be in [0, 604800] seconds, got '604801'"),
    ("--idle-exit", "soon", "expected a number of seconds, got 'soon'"),
    ("--exit-when-idle", "-1", "must be in [0, 604800] seconds, got '-1'"),
])
def test_bad_batch_flags_are_usage_errors_naming_the_flag(flag, value, why, capsys):
    from crossview.cli import main

    # A dead port: the usage error comes before any request (the worker would retry for an hour).
    with pytest.raises(SystemExit) as stopped:
        main(["worker", "--server", f"http://127.0.0.1:{free_port()}", flag, value])
    assert stopped.value.code == 2
    shown = "--idle-exit/--exit-when-idle" if flag != "--max-runs" else flag
    assert f"argument {shown}: {why}" in capsys.readouterr().err


@pytest.fixture
def tokens(settings):
    """(a user token, a worker token) in the settings' database."""
    from crossview.server.services.container import Services

    services = Services.open(settings)
    try:
        yield services.tokens.create("tester", "user")[1], services.tokens.create("batch", "worker")[1]
    finally:
        services.close()


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_idle_exit_ends_the_worker_and_max_runs_stops_after_n(settings, synth_folder, tokens, tmp_path):
    import httpx

    from crossview.server.services.container import Services

    user, worker_token = tokens
    token_file = tmp_path / "worker-token"
    token_file.write_text(worker_token + "\n")
    with serve_process(settings, "--workers", "0", "--require-tokens") as url:
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {user}"}, timeout=60) as api:
            services = Services.open(settings)
            try:
                rig = loaded_rig(api, synth_folder)
                spec = {"iterations": 2, "eval_interval": 2, "log_interval": 2, "checkpoint_interval": 2}
                first, second = queue_runs(services, rig, [("no_aug", ["cam00", "cam01"])] * 2, spec=spec)
                common = ("--server", url, "--token-file", str(token_file), "--threads", "1", "--no-warm-up",
                          "--poll-seconds", "0.2", "--cache-dir", str(tmp_path / "cache"))
                # --max-runs 1: one run trained, then exit 0 with the other still queued.
                done = worker_cli(*common, "--max-runs", "1", timeout=180)
                assert done.returncode == 0, done.stderr[-3000:]
                assert services.runs.get(first).state == "succeeded"
                assert services.runs.get(second).state == "queued"
                # --idle-exit 1: the second run, then an empty queue for 1 s, then exit 0.
                done = worker_cli(*common, "--idle-exit", "1", timeout=180)
                assert done.returncode == 0, done.stderr[-3000:]
                assert services.runs.get(second).state == "succeeded"
                # Timed by the worker's own log, from the run's end to the stop: a process start
                # under load (this test's whole call took 121 s beside six CPU hogs) is not in it.
                finished = logged_at(done.stderr, f"run {second} succeeded")
                stopping = logged_at(done.stderr, "the queue stayed empty for 1 s: stopping")
                assert 1 <= stopping - finished < IDLE_STOP_SECONDS, done.stderr[-3000:]
            finally:
                services.close()


# The same worker with ``gc.freeze`` made a no-op: its exit as it was before worker/cli.py froze
# the heap, the reference the idle exit's CPU is measured against on the same machine, at the
# same time.
WITHOUT_FREEZE = ("-c", "import gc, sys; gc.freeze = lambda: None; from crossview.cli import main; sys.exit(main())")


def idle_exit(url: str, token: str, tmp_path: Path, name: str, interpreter_args: tuple[str, ...]) -> tuple[float, float]:
    """Start an idle ``crossview worker`` (``python INTERPRETER_ARGS worker ...``), let it poll an
    empty queue, SIGTERM it: (wall seconds to its exit, CPU seconds it spent on the exit)."""
    log = tmp_path / f"{name}.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, *interpreter_args, "worker", "--server", url,
                                 "--token", token, "--threads", "1", "--no-warm-up",
                                 "--poll-seconds", "0.2", "--cache-dir", str(tmp_path / "cache")],
                                stdout=out, stderr=subprocess.STDOUT)
    try:
        wait_for(lambda: "registered as" in log.read_text(), 60, "the worker to register")
        time.sleep(0.5)  # idle: a few empty polls
        cpu_before = cpu_seconds(proc.pid)
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        while not (reaped := os.wait4(proc.pid, os.WNOHANG))[0]:  # wait4: the child's CPU time, all of it
            assert time.monotonic() - sent < 10, f"no exit 10 s after SIGTERM: {log.read_text()[-3000:]}"
            time.sleep(0.01)
        took = time.monotonic() - sent
        _, status, usage = reaped
        proc.returncode = os.waitstatus_to_exitcode(status)
        assert proc.returncode == 0, log.read_text()[-3000:]
        assert "SIGTERM: stopping" in log.read_text()
        return took, usage.ru_utime + usage.ru_stime - cpu_before
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_sigterm_on_an_idle_worker_exits_0_at_once(settings, tokens, tmp_path):
    """The whole exit, the interpreter's shutdown included, against the same exit without
    worker/cli.py's ``gc.freeze`` (docs/benchmarks.md "Worker exit"). Measured alone here: 0.15-0.19
    s of CPU with the freeze, 0.66-0.77 s without it. The CPU seconds tell the two apart whatever
    the machine's load; an absolute CPU bound did not: CI's loaded 2-core machine once spent 0.45 s
    on the frozen exit that takes 0.13-0.19 s here under four CPU hogs (2026-12-21). So the two
    exits are measured in turns, twice each, and the least of each (the least disturbed) compared.
    The wall bound catches a wait (a thread sleeping its interval, a join)."""
    _, worker_token = tokens
    with serve_process(settings, "--workers", "0", "--require-tokens") as url:
        frozen, unfrozen = [], []
        for turn in range(2):
            frozen.append(idle_exit(url, worker_token, tmp_path, f"frozen-{turn}", ("-m", "crossview.cli")))
            unfrozen.append(idle_exit(url, worker_token, tmp_path, f"unfrozen-{turn}", WITHOUT_FREEZE))
    cpu, reference = min(c for _, c in frozen), min(c for _, c in unfrozen)
    assert max(w for w, _ in frozen) < IDLE_EXIT_WALL, f"the idle worker took {frozen} (wall s, CPU s) to exit"
    assert cpu < IDLE_EXIT_CPU_SHARE * reference, (
        f"the idle worker's exit cost {cpu:.2f} s of CPU, the same exit without gc.freeze {reference:.2f} s "
        f"(all: frozen {frozen}, unfrozen {unfrozen})")


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_sigterm_in_the_warm_up_stops_it_and_exits_0(settings, tokens, tmp_path):
    """The warm-up (worker/warmup.py, 10-50 s on a loaded machine) holds no lease and sends
    nothing: SIGTERM ends it instead of waiting for it (crossview serve's teardown waited 20 s on
    three workers' warm-ups, tests/worker/test_gpus.py)."""
    _, worker_token = tokens
    with serve_process(settings, "--workers", "0", "--require-tokens") as url:
        log = tmp_path / "worker.log"
        with open(log, "wb") as out:
            proc = subprocess.Popen([sys.executable, "-m", "crossview.cli", "worker", "--server", url,
                                     "--token", worker_token, "--threads", "1", "--poll-seconds", "0.2",
                                     "--cache-dir", str(tmp_path / "cache")], stdout=out, stderr=subprocess.STDOUT)
        try:
            wait_for(lambda: "warming up before the first claim" in log.read_text(), 60, "the warm-up to start")
            sent = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=60) == 0, log.read_text()[-3000:]
            took = time.monotonic() - sent
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    text = log.read_text()
    assert "warm-up stopped (SIGTERM before any claim)" in text and "warmed up in" not in text, text[-3000:]
    assert took < 10, f"{took:.1f} s from SIGTERM to the exit: {text[-3000:]}"
