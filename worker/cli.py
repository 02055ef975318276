"""Run a worker: ``crossview worker --server URL --token T``.

The worker registers with the server, claims queued runs one after another, fetches their rig
data into its cache, trains them and sends metrics, recordings, checkpoints and results back
(docs/service.md, "Workers"). SIGTERM stops it after the current iteration: the run is
checkpointed and released to the queue.
"""
from __future__ import annotations

import argparse
import math
import os
import socket
import sys
from pathlib import Path

MAX_RUNS = 1_000_000           # --max-runs: a bound, not a budget anyone reaches
MAX_IDLE_SECONDS = 7 * 86400   # --idle-exit: a week; a longer wait is a worker that never ends


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "crossview-worker"


def read_token_file(path: Path, timeout: float = 300.0) -> str:
    """The first line of ``path``, once the file exists and holds one."""
    import time

    deadline = time.monotonic() + timeout
    while True:
        if path.is_file() and (text := path.read_text().strip()):
            return text.splitlines()[0].strip()
        if time.monotonic() > deadline:
            raise FileNotFoundError(f"--token-file {path}: no token appeared in {timeout:.0f} s")
        time.sleep(0.5)


def run_count(text: str) -> int:
    """--max-runs: a whole number in [1, MAX_RUNS] (argparse names the flag in its usage error)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    if value > MAX_RUNS:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_RUNS}, got {value}")
    return value


def idle_seconds(text: str) -> float:
    """--idle-exit: seconds in [0, MAX_IDLE_SECONDS]; 0 exits at the first empty poll."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not math.isfinite(value) or not 0 <= value <= MAX_IDLE_SECONDS:
        raise argparse.ArgumentTypeError(f"must be in [0, {MAX_IDLE_SECONDS}] seconds, got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--server", default=os.environ.get("CROSSVIEW_SERVER", "http://127.0.0.1:8000"),
                        help="the server's URL (default CROSSVIEW_SERVER or http://127.0.0.1:8000)")
    parser.add_argument("--token", default=os.environ.get("CROSSVIEW_WORKER_TOKEN"),
                        help="a worker token (crossview token create NAME --role worker; default "
                             "CROSSVIEW_WORKER_TOKEN); none for a server without tokens")
    parser.add_argument("--token-file", default=os.environ.get("CROSSVIEW_WORKER_TOKEN_FILE"),
                        help="read the token from this file, waiting for it to appear (docker-compose.yml: the "
                             "server writes it to a shared volume)")
    parser.add_argument("--name", default=None, help="the worker's name, a name (crossview.names: letters, digits, "
                        "'.', '_', '-'; default <host>-<pid>)")
    parser.add_argument("--cache-dir", default=os.environ.get("CROSSVIEW_WORKER_CACHE"),
                        help="blob cache and work folder (default CROSSVIEW_WORKER_CACHE or "
                             "~/.cache/crossview-worker); workers of one machine may share it")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch and numba threads (default: the machine's cores, or CROSSVIEW_WORKER_THREADS)")
    parser.add_argument("--device", default=os.environ.get("CROSSVIEW_WORKER_DEVICE", "auto"),
                        help="auto, cpu, cuda or cuda:N: where runs whose spec says device auto train (default "
                             "CROSSVIEW_WORKER_DEVICE or auto: the first GPU this process sees, else the CPU)")
    parser.add_argument("--weights-dir", dest="weights_dirs", action="append", metavar="DIR",
                        default=None,
                        help="a folder whose files a run's spec may name as init or backbone_weights (repeatable; "
                             "default CROSSVIEW_WORKER_WEIGHTS_DIRS, folders separated by ':'; none: a run whose "
                             "spec names a file fails, init run:ID still works)")
    parser.add_argument("--poll-seconds", type=float, default=0.5,
                        help="an idle worker asks for a run this often (a queued run starts within it)")
    parser.add_argument("--upload-seconds", type=float, default=3.0,
                        help="send the recording at least this often while training")
    # A batch job's worker (deploy/slurm/worker.sbatch) ends by itself with these two.
    parser.add_argument("--max-runs", type=run_count, default=None, metavar="N",
                        help=f"exit (status 0) after N runs, 1 to {MAX_RUNS}")
    parser.add_argument("--idle-exit", "--exit-when-idle", dest="exit_when_idle", type=idle_seconds, default=None,
                        metavar="SECONDS", help="exit (status 0) once the queue stayed empty this long, "
                                                f"0 to {MAX_IDLE_SECONDS} (0: at the first empty poll)")
    parser.add_argument("--no-warm-up", dest="warm_up", action="store_false",
                        help="claim at once, without first training a tiny run of its own (which pays the "
                             "process's one-off imports and numba kernels before any lease is held)")
    parser.add_argument("--parent-pid", type=int, default=None,
                        help="stop (as on SIGTERM) once this process is gone (crossview serve --workers)")
    parser.add_argument("--log-level", default="INFO")


def weights_dirs(args: argparse.Namespace) -> list[str]:
    """--weights-dir's folders, or CROSSVIEW_WORKER_WEIGHTS_DIRS's when no flag gave one."""
    if args.weights_dirs is not None:
        return list(args.weights_dirs)
    from crossview.worker.spec_files import ENV_VAR

    return [part for part in os.environ.get(ENV_VAR, "").split(os.pathsep) if part]


def default_worker_name() -> str:
    """``<host>-<pid>``, the host name made a name (the server refuses a worker name that is not one)."""
    from crossview.names import name_from

    return f"{name_from(socket.gethostname(), 'worker')[:80]}-{os.getpid()}"


def run(args: argparse.Namespace) -> int:
    import logging

    from crossview.threads import apply_threads, available_cores

    threads = args.threads or int(os.environ.get("CROSSVIEW_WORKER_THREADS", 0)) or available_cores()
    apply_threads(threads)  # before the trainer's modules load their thread pools

    from crossview.worker.agent import Worker, WorkerOptions
    from crossview.worker.device import DeviceError, resolve
    from crossview.worker.spec_files import resolve_folders

    try:
        device = resolve(args.device)
        folders = resolve_folders(weights_dirs(args))
    except (DeviceError, ValueError) as exc:
        print(f"crossview worker: error: {exc}", file=sys.stderr)
        return 2

    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per request would drown the run's log
    options = WorkerOptions(server=args.server, token=args.token,
                            name=args.name or default_worker_name(),
                            cache_dir=Path(args.cache_dir) if args.cache_dir else default_cache_dir(),
                            device=device, poll_seconds=args.poll_seconds, upload_seconds=args.upload_seconds,
                            max_runs=args.max_runs, exit_when_idle=args.exit_when_idle, warm_up=args.warm_up,
                            weights_dirs=folders)
    if args.token_file and not args.token:
        options.token = read_token_file(Path(args.token_file))
    worker = Worker(options)
    worker.install_signal_handlers()
    if args.parent_pid:
        worker.stop_with_parent(args.parent_pid)
    try:
        return worker.run_forever()
    finally:
        worker.close()
        exit_without_final_collections()


def exit_without_final_collections() -> None:
    """Let the interpreter's shutdown skip the heap the worker built (call it last, once the run is
    released and every file closed).

    A worker holds torch, numba, rerun and OpenCV: some million objects. At exit Python clears
    every module and runs full garbage collections over all of them; that took 2-3.7 s of CPU on
    a loaded machine after the worker's main had returned (docs/benchmarks.md "Test suite time").
    ``gc.freeze`` moves every object to the permanent generation, which those collections skip:
    atexit handlers, the threading module's join of non-daemon threads, stream flushes and
    reference-count frees still run; only the cycles among the frozen objects are left for the
    operating system to reclaim with the process.
    """
    import gc

    gc.freeze()
