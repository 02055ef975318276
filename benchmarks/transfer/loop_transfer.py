"""Where the transfer's time goes inside the training loop: one `cross` run, timed per call.

    .venv/bin/python benchmarks/transfer/loop_transfer.py RIG [--method direct|rectified] [--iterations 200]
        [--labeled cam06,cam12] [--size 96] [--preset small] [--threads 1] [--search auto|tensor]

Runs crossview.train.loop.train on RIG (e.g. a rig of benchmarks/reproduction/reproduce.py) and prints the
loop's own measurements (median seconds per step, the transfer forward share) and, from
wrappers around the calls, the median time per step of the whole `shape_transfer_many` call,
of the compiled search kernel, and of building or fetching one plan (`plan_for`).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("rig")
    p.add_argument("--method", default="direct", choices=["direct", "rectified"])
    p.add_argument("--iterations", type=int, default=200)
    p.add_argument("--labeled", default="cam06,cam12")
    p.add_argument("--size", type=int, default=96)
    p.add_argument("--preset", default="small")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--search", default="auto", choices=["auto", "tensor"])
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    from crossview.geometry.transfer import api, search, search_mode
    from crossview.train import loop, method
    from crossview.train.data import load_rig_data
    from crossview.train.spec import ExperimentSpec

    times: dict[str, list[float]] = {"shape_transfer_many": [], "kernel": [], "plan_for": []}

    def timed(name, fn, keep=lambda *a, **k: True):
        def wrapper(*a, **k):
            start = time.perf_counter()
            out = fn(*a, **k)
            if keep(*a, **k):
                times[name].append(time.perf_counter() - start)
            return out
        return wrapper

    # Each wrapper replaces the name in the module that calls it: the method calls
    # shape_transfer_many, search.search_rays the compiled kernel, the api's entry points plan_for.
    method.shape_transfer_many = timed("shape_transfer_many", method.shape_transfer_many)
    # Only the training step's kernel calls (jobs combined), not the priors' single transfers.
    search.best_samples_compiled = timed("kernel", search.best_samples_compiled,
                                         keep=lambda maps, plan: plan.job is not None)
    api.plan_for = timed("plan_for", api.plan_for)

    labeled = args.labeled.split(",")
    data, eval_set = load_rig_data(args.rig, labeled, size=args.size)
    spec = ExperimentSpec(rig=args.rig, labeled_cameras=labeled, method="cross", preset=args.preset,
                          input_size=args.size, iterations=args.iterations, eval_interval=10**6, lr=3e-3,
                          transfer_method=args.method, device="cpu", seed=5)
    with search_mode(args.search):
        result = loop.train(spec, data, eval_set, priors=loop.prepare_priors(spec, data))
    print(f"rig {args.rig}, method {args.method}, search {args.search}, {args.iterations} iterations, "
          f"{args.threads} thread(s)")
    print(f"median s / step {result.seconds_per_iteration:.4f}, transfer forward share {result.transfer_forward_share:.1%}")
    for name, values in times.items():
        if values:
            print(f"{name}: {len(values)} calls, median {1e3 * statistics.median(values):.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
