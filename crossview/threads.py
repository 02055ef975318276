"""Threads per worker: workers on one machine share its cores, so each takes its share.

One helper for both sides: ``crossview serve --workers N`` gives each local worker its share
(server/cli/local_workers.py), and ``crossview worker --threads`` sets its count (worker/cli.py)
before the trainer's modules start their thread pools.

Measured on the 2-core development machine (issue "Workers"): a training that shares the cores
with another 2-thread training ran 6 times slower per iteration than with one thread each.
The counts are set in the environment for the libraries that have not loaded yet (their thread
pools read it once), and through their APIs for those already loaded (``crossview``'s parser
loads torch and numba before a subcommand runs).
"""
from __future__ import annotations

import contextlib
import os
import sys
from typing import Iterator

THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS")
# A bound on a requested count (parsed from the command line or the environment).
MAX_THREADS = 1024


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def threads_per_worker(workers: int, cores: int | None = None) -> int:
    """Threads for each of ``workers`` so that together they never exceed the cores (at least 1)."""
    cores = available_cores() if cores is None else cores
    return max(1, cores // max(1, workers))


def thread_environment(threads: int) -> dict[str, str]:
    """The environment that sets ``threads`` for the libraries that have not loaded yet."""
    return {name: str(threads) for name in THREAD_VARIABLES}


def apply_threads(threads: int) -> None:
    """``threads`` for torch and numba in this process, loaded or not."""
    environment = thread_environment(threads)
    if "numba" in sys.modules:
        # numba read NUMBA_NUM_THREADS at import (its pool's size) and refuses a changed value
        # later; set_num_threads below limits it instead.
        environment.pop("NUMBA_NUM_THREADS")
    os.environ.update(environment)
    import torch

    torch.set_num_threads(threads)
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency of crossview
        return
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))


def threads_for_run(requested: int | None = None) -> int:
    """The threads one run trains with (``crossview train`` and ``compare``, issue 24): ``requested``,
    else ``OMP_NUM_THREADS`` where the caller set it (a worker's share, a benchmark's one thread),
    else every core this process may use: one run on an idle machine uses all of it.

    Raises ValueError naming the bad count (``--threads``, or ``OMP_NUM_THREADS``).
    """
    if requested is not None:
        if isinstance(requested, bool) or not isinstance(requested, int) or not 1 <= requested <= MAX_THREADS:
            raise ValueError(f"--threads: expected a count in 1..{MAX_THREADS}, got {requested!r}")
        return requested
    text = os.environ.get("OMP_NUM_THREADS", "").strip()
    if text:
        if not text.isdigit() or not 1 <= int(text) <= MAX_THREADS:
            raise ValueError(f"OMP_NUM_THREADS: expected a count in 1..{MAX_THREADS}, got {text!r}")
        return int(text)
    return available_cores()


@contextlib.contextmanager
def threads_applied(threads: int) -> Iterator[None]:
    """``apply_threads(threads)`` for the block, then the counts and the environment as they were
    (``crossview train`` and ``compare`` run in-process too, e.g. in tests, and must not leave
    their count behind)."""
    import torch

    saved_env = {name: os.environ.get(name) for name in THREAD_VARIABLES}
    saved_torch = torch.get_num_threads()
    numba = sys.modules.get("numba")
    saved_numba = numba.get_num_threads() if numba is not None else None
    apply_threads(threads)
    try:
        yield
    finally:
        for name, value in saved_env.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
        # numba first: on its OpenMP layer its count is the OpenMP runtime's, which torch shares.
        if saved_numba is not None:
            numba.set_num_threads(saved_numba)
        torch.set_num_threads(saved_torch)
