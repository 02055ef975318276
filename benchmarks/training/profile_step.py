"""Where a training step's time goes, per rig family of docs/regimes.md (issue 24, item 1).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/training/profile_step.py \
        [--families dome48,ring48,...] [--seed 100] [--labeled 2] [--iterations 40] [--warmup 5] \
        [--loop-iterations 40] [--threads 1] [--size 96] [--preset small] [--rigs /tmp/profile-rigs] \
        [--clock wall|process] [--out benchmarks/results/profile_step.json]

Per family (its rig as benchmarks/reproduction/regime.py writes it, at seed ``--seed``; the
labeled views drawn as ``crossview compare`` draws them at that seed from half of the cameras):

1. **The loop's own figures**: ``crossview.train.loop.train`` of ``no_aug`` and ``cross`` for
   ``--loop-iterations`` steps (no evaluation, no recording), printing its median seconds per
   step and the transfer forward share, the two numbers docs/reproduction.md reports and the
   issue's acceptance reads (cross <= 2x no_aug, share < 15%).
2. **A cross step taken apart**: the loop's stages, one after another, each timed (with a CUDA
   synchronisation around it on a GPU): ``data`` (sampling, images, colour augmentation,
   labels), ``net forward`` (both Siamese passes and the softmax), ``losses`` (L_L and L_P),
   ``transfer forward`` (L_S's bounds, split below), ``L_S``, ``transfer backward`` (the gradient
   of lambda_s L_S down to the branch's probabilities), ``net backward`` (the rest of the
   backward pass), ``optimizer`` and ``metrics callback`` (the offline trainer's JSON line).
   The transfer forward is split into ``plan`` (the step's combined plan), ``search`` (the
   conservative table and the winners, compiled on CPU), ``bound`` (the winners' values with
   autograd) and the rest (inputs, evidence, tolerance). ``recording`` is the
   recorder's view transfer and network pass (``spec.record_views`` views) once per
   ``spec.log_interval`` steps, amortised per step. Gradients are the loop's: L_S's gradient is
   taken into a detached copy of the branch's probabilities and passed on to the network, which
   is the same chain rule split in two.

Medians over ``--iterations`` after ``--warmup`` steps. ``--clock process`` times with the
process's CPU time instead of the wall clock, the loop's own figures included (its clock is
swapped for the run): on a machine shared with other jobs, with one thread, CPU time is what
the step costs and the wall clock mostly measures the other jobs. Prints one table per family and a
summary, writes ``--out`` (JSON). Which code is measured is whatever ``crossview`` imports: run
it with ``PYTHONPATH`` at another checkout to measure that tree with this script.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "benchmarks" / "reproduction"))

FAMILIES = ("dome48", "ring48", "dome16", "handheld32", "dome64", "ring32", "dino", "temple")
STAGES = ("data", "net forward", "losses", "transfer forward", "L_S", "transfer backward", "net backward",
          "optimizer", "metrics callback", "recording (amortised)")
TRANSFER_PARTS = ("plan", "search", "bound", "other")
CLOCKS = {"wall": time.perf_counter, "process": time.process_time}


def family_spec(family: str, seed: int, labeled: int, args):
    """The family's rig (made once under --rigs) and the cross spec compare would run on it."""
    import regime  # benchmarks/reproduction/regime.py: the families and their rigs

    from crossview.compare import grid_specs, label_pool
    from crossview.formats.rig_folder import RigFolder
    from crossview.train.spec import ExperimentSpec

    rig, pool = regime.make_rig(family, seed, Path(args.rigs))
    names = RigFolder.open(rig).rig.names
    base = ExperimentSpec(rig=str(rig), labeled_count=1, preset=args.preset, input_size=args.size,
                          iterations=args.iterations + args.warmup, lr=3e-3, seed=seed, device=args.device,
                          record_views=0, eval_interval=10**6)
    specs = {s.method: s for s in grid_specs(base, names, ["no_aug", "cross"], [labeled], label_pool(names, pool))}
    return specs


class Timers:
    """Named wall-clock timers; ``sync`` is called at each boundary (CUDA: synchronise)."""

    def __init__(self, sync, clock):
        self.sync, self.clock = sync, clock
        self.values: dict[str, list[float]] = {}
        self.current: dict[str, float] = {}

    def add(self, name: str, seconds: float) -> None:
        self.current[name] = self.current.get(name, 0.0) + seconds

    def stage(self, name: str):
        timers = self

        class _Stage:
            def __enter__(self):
                timers.sync()
                self.started = timers.clock()

            def __exit__(self, *exc):
                timers.sync()
                timers.add(name, timers.clock() - self.started)

        return _Stage()

    def end_step(self, keep: bool) -> None:
        if keep:
            for name, value in self.current.items():
                self.values.setdefault(name, []).append(value)
        self.current = {}

    def medians(self) -> dict[str, float]:
        return {name: statistics.median(v) for name, v in self.values.items()}


def wrap_transfer_parts(timers: Timers):
    """Time the transfer's parts where the api and the search call them (module attributes)."""
    from crossview.geometry.transfer import api, search

    def timed(name, fn):
        def wrapper(*a, **k):
            timers.sync()
            started = timers.clock()
            out = fn(*a, **k)
            timers.sync()
            timers.add(name, timers.clock() - started)
            return out
        return wrapper

    originals = {}
    for module, attr, name in ((api, "combined_direct_plan_cpu", "plan"), (api, "combine_plans", "plan"),
                               (search, "best_samples_compiled", "search"), (search, "best_samples_pruned", "search"),
                               (search, "value_at_corners", "bound"), (search, "winners_value", "bound")):
        if hasattr(module, attr):
            originals[(module, attr)] = getattr(module, attr)
            setattr(module, attr, timed(name, getattr(module, attr)))
    # Names other trees of the transfer may add (this script also measures older and newer trees).
    for module, attr, name in ((api, "step_plan", "plan"),):
        if hasattr(module, attr) and (module, attr) not in originals:
            originals[(module, attr)] = getattr(module, attr)
            setattr(module, attr, timed(name, getattr(module, attr)))

    def restore():
        for (module, attr), fn in originals.items():
            setattr(module, attr, fn)
    return restore


def profile_cross(spec, data, eval_set, priors, args) -> dict:
    """The cross step of crossview.train.loop.train, stage by stage (see the module docstring)."""
    import numpy as np
    import torch

    from crossview.losses import cross_view_loss, labeled_loss
    from crossview.model import build_model
    from crossview.train import loop
    from crossview.train.data import color_augment
    from crossview.train.method import (Transfer, branch_forwarded, branch_logits, prior_term, sample_branch_views,
                                        triplet_bounds)
    from crossview.train.schedule import lr_at

    device = torch.device(args.device)
    sync = (lambda: torch.cuda.synchronize(device)) if device.type == "cuda" else (lambda: None)
    clock = CLOCKS[args.clock]
    timers = Timers(sync, clock)
    restore = wrap_transfer_parts(timers)
    choice, transfer = spec.cross_supervision, Transfer.of(spec, data)
    torch.manual_seed(spec.seed)
    model = build_model(spec.model, preset=spec.preset).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=lr_at(spec, 0), weight_decay=spec.weight_decay)
    rng = np.random.default_rng(spec.seed)
    aug = torch.Generator().manual_seed(spec.seed + 1)
    labeled_views = data.labeled_views()
    record_views = loop._pick_record_views(data, eval_set, spec.seed, 4)
    metrics_file = tempfile.TemporaryFile("w")
    record_seconds: list[float] = []
    model.train()
    try:
        for iteration in range(1, args.warmup + args.iterations + 1):
            keep = iteration > args.warmup
            step_started = clock()
            with timers.stage("data"):
                lr = lr_at(spec, iteration)
                for group in optimizer.param_groups:
                    group["lr"] = lr
                sup = [labeled_views[i] for i in rng.integers(len(labeled_views), size=spec.supervised_batch)]
                extra, triplets = sample_branch_views(spec.method, data, rng, triplet_batch=spec.triplet_batch,
                                                      labeled_per_triplet=choice.labeled_per_triplet)
                views = sup + extra
                idx_f = torch.tensor([v[0] for v in views])
                idx_c = torch.tensor([v[1] for v in views])
                images = data.images[idx_f, idx_c].to(device=device, dtype=torch.float32) / 255.0
                if spec.color_augment:
                    images = color_augment(images.cpu(), aug).to(device)
                n_sup = len(sup)
                labels = data.label_masks[idx_f[:n_sup], idx_c[:n_sup]].to(device).long()
            with timers.stage("net forward"):
                forwarded = branch_forwarded(data, extra, triplets, choice)  # the loop's branch
                supervised = model(images[:n_sup])
                logits = torch.cat([supervised, branch_logits(model, images[n_sup:], forwarded,
                                                              like=supervised.detach())])
                probs = torch.softmax(logits, dim=1)[:, 1]
            with timers.stage("losses"):
                rest = labeled_loss(logits[:n_sup], labels, foreground_weight=spec.foreground_weight)
                loss_prior = prior_term(probs[n_sup:], extra, data.labeled, priors)
                if loss_prior is not None:
                    rest = rest + spec.lambda_p * loss_prior
            branch = probs[n_sup:]
            leaf = branch.detach().requires_grad_(True)
            before = dict(timers.current)
            with timers.stage("transfer forward"):
                p = leaf.reshape(len(triplets), 3, *leaf.shape[-2:])
                beliefs, upper, _ = triplet_bounds(data, triplets, p, choice, threshold=spec.prior_threshold,
                                                   transfer=transfer)
            parts = sum(timers.current.get(k, 0.0) - before.get(k, 0.0) for k in TRANSFER_PARTS[:3])
            timers.add("other", timers.current["transfer forward"] - before.get("transfer forward", 0.0) - parts)
            with timers.stage("L_S"):
                loss_cross = spec.lambda_s * cross_view_loss(beliefs, upper)
            optimizer.zero_grad(set_to_none=True)
            with timers.stage("transfer backward"):
                (grad,) = torch.autograd.grad(loss_cross, leaf)
            with timers.stage("net backward"):
                torch.autograd.backward([rest, branch], [torch.ones_like(rest), grad])
            with timers.stage("optimizer"):
                optimizer.step()
            with timers.stage("metrics callback"):
                terms = {"loss/labeled": float(rest.detach()), "loss/cross": float(loss_cross.detach()), "lr": lr}
                metrics_file.write(json.dumps({"iteration": iteration, **terms}) + "\n")
            timers.add("step", clock() - step_started)
            timers.end_step(keep)
            if keep and len(record_seconds) < 3 and record_views:
                sync()
                started = clock()
                model.eval()
                loop._record(model, data, eval_set, transfer, device, record_views, priors)
                model.train()
                sync()
                record_seconds.append(clock() - started)
                timers.current = {}  # the recorder's own transfers are not the step's
    finally:
        restore()
        metrics_file.close()
    medians = timers.medians()
    medians["recording (amortised)"] = (statistics.median(record_seconds) / spec.log_interval
                                        if record_seconds else 0.0)
    return medians


def loop_figures(spec, data, eval_set, iterations: int, clock: str) -> dict:
    """The loop's own median s/step and transfer forward share, over ``iterations`` steps."""
    import types

    from crossview.train import loop, method

    spec = spec.model_copy(update={"iterations": iterations})
    priors = loop.prepare_priors(spec, data)
    saved = loop.time, method.time
    # The loop and L_S read time.perf_counter; with --clock process they read the CPU time.
    loop.time = method.time = types.SimpleNamespace(perf_counter=CLOCKS[clock])
    try:
        result = loop.train(spec, data, eval_set, priors=priors)
    finally:
        loop.time, method.time = saved
    return {"seconds_per_step": result.seconds_per_iteration, "transfer_forward_share": result.transfer_forward_share}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--families", default=",".join(FAMILIES))
    p.add_argument("--seed", type=int, default=100)
    p.add_argument("--labeled", type=int, default=2)
    p.add_argument("--iterations", type=int, default=40, help="profiled cross steps (after --warmup)")
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--loop-iterations", type=int, default=40, help="steps of each loop.train run (0: skip)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--size", type=int, default=96)
    p.add_argument("--preset", default="small")
    p.add_argument("--device", default="cpu")
    p.add_argument("--clock", default="wall", choices=sorted(CLOCKS))
    p.add_argument("--rigs", default=os.path.join(tempfile.gettempdir(), "crossview-profile-rigs"))
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "profile_step.json"))
    args = p.parse_args(argv)
    families = [f for f in args.families.split(",") if f]
    unknown = [f for f in families if f not in FAMILIES]
    if unknown:
        p.error(f"--families: {unknown} are not families of docs/regimes.md ({', '.join(FAMILIES)})")
    if not (1 <= args.threads <= 64):
        p.error("--threads: expected 1..64")

    import torch

    torch.set_num_threads(args.threads)
    import crossview
    from crossview.train import loop
    from crossview.train.data import load_rig_data

    report = {"command": " ".join(sys.argv), "crossview": str(Path(crossview.__file__).resolve().parent),
              "threads": args.threads, "clock": args.clock, "load_average": os.getloadavg(), "families": {}}
    print(f"crossview from {report['crossview']}, {args.threads} torch thread(s), {args.clock} clock, "
          f"load {os.getloadavg()}")
    for family in families:
        specs = family_spec(family, args.seed, args.labeled, args)
        spec = specs["cross"]
        data, eval_set = load_rig_data(spec.rig, spec.labeled_cameras, size=spec.input_size,
                                       crop_margin=spec.crop_margin, crop_mode=spec.crop_mode)
        entry: dict = {"labeled": spec.labeled_cameras, "cameras": len(data.cameras)}
        if args.loop_iterations:
            entry["loop"] = {m: loop_figures(specs[m], data, eval_set, args.loop_iterations, args.clock) for m in ("no_aug", "cross")}
        priors = loop.prepare_priors(spec, data)
        medians = profile_cross(spec, data, eval_set, priors, args)
        entry["stages_ms"] = {k: 1e3 * medians.get(k, 0.0) for k in (*STAGES, *TRANSFER_PARTS, "step")}
        report["families"][family] = entry
        step = medians["step"]
        print(f"\n{family} (seed {args.seed}, {len(data.cameras)} cameras, labeled {', '.join(spec.labeled_cameras)})")
        if "loop" in entry:
            no_aug, cross = entry["loop"]["no_aug"], entry["loop"]["cross"]
            print(f"  loop: no_aug {no_aug['seconds_per_step']:.4f} s/step, cross {cross['seconds_per_step']:.4f} "
                  f"s/step ({cross['seconds_per_step'] / no_aug['seconds_per_step']:.2f}x), transfer forward "
                  f"share {cross['transfer_forward_share']:.1%}")
        print(f"  | stage | ms | share of the step ({1e3 * step:.1f} ms) |")
        for k in STAGES:
            print(f"  | {k} | {1e3 * medians.get(k, 0.0):.2f} | {medians.get(k, 0.0) / step:.1%} |")
            if k == "transfer forward":
                for part in TRANSFER_PARTS:
                    print(f"  |   {part} | {1e3 * medians.get(part, 0.0):.2f} | {medians.get(part, 0.0) / step:.1%} |")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1) + "\n")
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
