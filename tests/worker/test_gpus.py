"""Every GPU of a machine (issue 21, point 5): ``crossview serve --gpus 0,1`` pins each local worker
to its GPU with CUDA_VISIBLE_DEVICES, and each worker reports the device it really trains on.

There is no GPU here: each real local worker process reads its CUDA_VISIBLE_DEVICES back and
reports it in its registration (GET /api/workers), with the device it resolved (``cpu`` where
torch sees no CUDA). ``--device`` values this machine cannot train on end the worker at once
with status 2 and a message naming them.
"""
from __future__ import annotations

import subprocess
import sys

import httpx
import pytest

from crossview.server.cli.local_workers import gpu_of, parse_gpus, threads_per_worker
from tests.server.conftest import serve_process
from tests.worker.service import wait_for


def test_gpus_parse_bounded_and_round_robin():
    assert parse_gpus("0,1") == [0, 1] and parse_gpus("3") == [3] and parse_gpus(" 2, 0") == [2, 0]
    for bad, named in [("0,x", "'x'"), ("", "''"), ("1,,2", "''"), ("-1", "'-1'"), ("256", "'256'"),
                       ("0,0", "GPU 0 is given twice"), ("１", "'１'"), ("9" * 30, "'99999999999999999999'"),
                       (",".join(map(str, range(65))), "65 GPUs given")]:
        with pytest.raises(ValueError, match=named):
            parse_gpus(bad)
    assert [gpu_of(i, [1, 0]) for i in range(5)] == [1, 0, 1, 0, 1]


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "crossview.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("args, message", [
    (["--gpus", "0,x"], "argument --gpus: 'x' is not a GPU index (0 to 255)"),
    (["--gpus", "1,1"], "argument --gpus: GPU 1 is given twice"),
    (["--gpus", "0,1", "--workers", "1"], "--workers 1 cannot use the 2 GPUs of --gpus 0,1"),
    (["--gpus", "0", "--workers", "0"], "--gpus needs local workers to pin (--workers is 0)"),
    (["--workers", "-1"], "--workers -1: expected 0 to 256"),
])
def test_serve_refuses_bad_gpus_naming_them(args, message, tmp_path):
    done = cli("serve", "--data-dir", str(tmp_path / "data"), *args)
    assert done.returncode == 2 and message in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert not (tmp_path / "data" / "crossview.db").exists()  # refused before anything was opened


@pytest.mark.parametrize("device, message", [
    ("cuda:999", "--device cuda:999: "),  # no machine has it: CUDA unavailable, or too few devices
    ("gpu", "--device 'gpu': expected auto, cpu, cuda or cuda:N"),
    ("cuda:1234", "--device 'cuda:1234': expected auto, cpu, cuda or cuda:N"),
])
def test_worker_refuses_a_device_it_cannot_train_on(device, message):
    # The server's URL is never reached: the device is checked first.
    done = cli("worker", "--server", "http://127.0.0.1:9", "--device", device)
    assert done.returncode == 2 and f"crossview worker: error: {message}" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr


def test_worker_without_cuda_says_so_for_cuda():
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA: --device cuda is valid here")
    done = cli("worker", "--server", "http://127.0.0.1:9", "--device", "cuda:1")
    assert done.returncode == 2, done.stderr
    assert "--device cuda:1: CUDA is not available to this process" in done.stderr, done.stderr


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_serve_gpus_pins_each_local_worker(settings):
    import torch

    with serve_process(settings, "--workers", "3", "--gpus", "1,0") as url:
        def registered():
            workers = httpx.get(f"{url}/api/workers", timeout=30).json()["workers"]
            return workers if len(workers) == 3 else None
        workers = wait_for(registered, 120, "three local workers to register")
        log = next(settings.data_dir.parent.glob("serve-*.log")).read_text()
    devices = {w["name"]: w["device"] for w in workers}
    # Worker k is pinned to GPU gpus[k mod 2]; the value is what that worker's own process read.
    pinned = {"local-0": "1", "local-1": "0", "local-2": "1"}
    for name, gpu in pinned.items():
        assert devices[name].endswith(f", CUDA_VISIBLE_DEVICES={gpu})"), devices
        # The device it trains on: its first visible GPU, or the CPU where torch has no CUDA.
        assert devices[name].startswith("cuda:0 (" if torch.cuda.is_available() else "cpu ("), devices
    threads = threads_per_worker(3)
    assert f"3 local worker(s), {threads} thread(s) each, on GPUs 1,0,1 (pids" in log, log[-3000:]
