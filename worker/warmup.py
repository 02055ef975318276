"""Before its first claim, a worker trains a tiny synthetic run of its own (nothing is sent).

A process's first training pays one-off costs that later ones do not: torch imports its
compiler stack when the first optimizer is built, numba loads (or, with no cache yet,
compiles) the shape-transfer kernels, rerun and OpenCV start. Those hold the interpreter lock
for seconds on a loaded machine, so during a claimed run they starve the heartbeat thread and
a short lease lapses (the fault tests needed 8 s leases, 3 s ones lapsed). Paid here, before the
worker holds any lease, they cost no run anything (``crossview worker --no-warm-up`` skips it).
"""
from __future__ import annotations

import logging
import tempfile
import time
from pathlib import Path

log = logging.getLogger("crossview.worker")

# A cross run touches every path of the loop a run uses: the bootstrap of the prior, hull
# priors, shape transfer (the numba kernels), evaluation, recording and a checkpoint.
WARMUP_SPEC = {"name": "warm-up", "preset": "tiny", "method": "cross", "input_size": 32, "iterations": 2,
               "bootstrap_iterations": 1, "eval_interval": 2, "log_interval": 2, "checkpoint_interval": 2,
               "record_views": 1, "supervised_batch": 2, "triplet_batch": 1, "device": "cpu", "seed": 0,
               "labeled_cameras": ["cam00", "cam01"]}


def warm_up() -> float:
    """Train the warm-up run in a temporary folder; returns the seconds it took."""
    from crossview.synth.make import make_scene
    from crossview.train.offline import run_offline
    from crossview.train.spec import spec_from_dict

    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="crossview-warm-up-") as tmp:
        rig = make_scene("dome", cameras=4, frames=1, size=(32, 24), seed=0).write(Path(tmp) / "rig")
        run_offline(spec_from_dict({**WARMUP_SPEC, "rig": str(rig)}), Path(tmp) / "run", progress=False)
    seconds = time.perf_counter() - started
    log.info("warmed up in %.1f s (a tiny run of its own: imports, numba kernels)", seconds)
    return seconds
