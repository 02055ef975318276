"""Warm start measured: a run on one held-out family started from a run on another, against the
same run from scratch (issue 25, "Start from what a lab has"; docs/warm-start.md).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/warm_start.py
        [--source dome64 --target ring32 --seeds 100,101,102 --at 100,300,600]
        [--json benchmarks/results/warm_start.json --doc docs/warm-start.md --out runs/warm-start]
    .venv/bin/python benchmarks/warm_start.py --smoke --out /tmp/ws --json /tmp/ws/w.json --doc /tmp/ws/w.md

Per seed s (a scene's seed and a run's: docs/regimes.md "Split", held-out seeds only):

1. source: the ``--source`` family's rig at seed s, ``--source-labeled`` labeled views drawn from
   half of its cameras, trained ``--source-iterations`` with the spec's defaults (the lab's
   finished run on monkey A);
2. scratch: the ``--target`` family's rig at seed s, ``--labeled`` labeled views, trained
   ``max(--at)`` iterations from scratch, evaluated on every unlabeled camera at each of ``--at``;
3. warm: the same run (same labeled draw, same seed, same sampling) with ``init`` = the source's
   checkpoint: only its weights; optimizer, schedule and iterations start afresh.

Both target runs evaluate inside one run of ``max(--at)`` iterations (``eval_interval`` the
milestones' gcd), so the IoU "after 100 iterations" is that of a run whose cosine schedule spans
600, not of a run of 100. Settings as docs/regimes.md's measurements: ``--preset small --size 96
--lr 3e-3``, method ``--method`` (the spec's default, cross), one torch thread.

Prints a markdown table (mean ± sd over seeds of scratch, warm and warm - scratch at each
milestone), writes ``--json`` and, between the markers of ``--doc``, the table and the command.
``--smoke``: a tiny form of the same path for the test suite (8-camera rigs at 64x48, preset tiny,
32 px, 3 source labels, milestones 2 and 4, seeds 100 and 101): seconds, its numbers mean nothing.
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from functools import reduce
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks" / "reproduction"))

import regime  # noqa: E402  (docs/regimes.md: the families and the split)

BEGIN, END = "<!-- warm_start.py: begin -->", "<!-- warm_start.py: end -->"
SMOKE = dict(cameras=8, image_size=(64, 48), source_labeled=3, preset="tiny", size=32, source_iterations=4, at=(2, 4),
             seeds=(100, 101), extra=dict(supervised_batch=2, triplet_batch=1, bootstrap_iterations=2,
                                          warmup_iterations=1))


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", default="dome64", help="held-out family the source run trains on")
    parser.add_argument("--target", default="ring32", help="held-out family started from it")
    parser.add_argument("--seeds", default=None, help="comma list (default: the target's held-out seeds)")
    parser.add_argument("--at", default="100,300,600", help="iterations at which IoU is reported")
    parser.add_argument("--source-iterations", type=int, default=600)
    parser.add_argument("--source-labeled", type=int, default=5)
    parser.add_argument("--labeled", type=int, default=2)
    parser.add_argument("--method", default="cross", choices=("no_aug", "prior", "cross"))
    parser.add_argument("--preset", default="small")
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--lr", type=float, default=3e-3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--smoke", action="store_true", help="the test suite's seconds-long form")
    parser.add_argument("--out", default="runs/warm-start", help="folder of the runs")
    parser.add_argument("--json", default="benchmarks/results/warm_start.json")
    parser.add_argument("--doc", default="docs/warm-start.md", help="markdown page whose marked section is rewritten")
    args = parser.parse_args(argv)
    for family in (args.source, args.target):
        if family not in regime.FAMILIES or "middlebury" in regime.FAMILIES[family]:
            parser.error(f"{family!r}: a synthetic family of docs/regimes.md (not dino or temple)")
    if args.source == args.target:
        parser.error("--source and --target: two families (a warm start from another subject)")
    args.at = sorted({int(k) for k in args.at.split(",")})
    args.seeds = [int(s) for s in args.seeds.split(",")] if args.seeds else list(regime.seeds_of("heldout", args.target))
    if args.smoke:
        args.preset, args.size = SMOKE["preset"], SMOKE["size"]
        args.source_iterations, args.at, args.seeds = SMOKE["source_iterations"], list(SMOKE["at"]), list(SMOKE["seeds"])
        args.source_labeled = SMOKE["source_labeled"]
    wrong = regime.wrong_side("heldout", [args.source, args.target], args.seeds)
    if wrong:
        parser.error(f"{wrong}: not on the held-out side of docs/regimes.md's split")
    if min(args.at) < 1:
        parser.error("--at: iterations >= 1")
    return args


def rig_of(family: str, seed: int, args) -> tuple[str, list[str]]:
    """The family's rig folder at ``seed`` and its label pool (half of the cameras)."""
    from crossview.compare import label_pool
    from crossview.formats.rig_folder import RigFolder
    from crossview.synth import make_scene

    folder = Path(args.out) / "rigs" / f"{family}-s{seed}"
    settings = dict(regime.FAMILIES[family])
    size = regime.IMAGE_SIZE
    if args.smoke:
        settings["cameras"], size = SMOKE["cameras"], SMOKE["image_size"]
    if not (folder / "rig.json").exists():
        make_scene(frames=1, size=size, seed=seed, **settings).write(folder, force=True)
    return str(folder), label_pool(RigFolder.open(folder).rig.names, "half")


def train_one(name: str, rig: tuple[str, list[str]], labeled: int, iterations: int, seed: int, args,
              init: str | None = None, eval_interval: int | None = None) -> tuple[Path, list[tuple[int, float]]]:
    """One run into OUT/name: its checkpoint's path and its (iteration, IoU) evaluations."""
    from crossview.train.offline import run_offline
    from crossview.train.spec import ExperimentSpec

    folder, pool = rig
    spec = ExperimentSpec(rig=folder, labeled_count=labeled, label_pool=pool, method=args.method, preset=args.preset,
                          input_size=args.size, iterations=iterations, lr=args.lr, seed=seed, device="cpu",
                          record_views=0, eval_interval=eval_interval or iterations, checkpoint_interval=iterations,
                          init=init, **(SMOKE["extra"] if args.smoke else {}))
    out = Path(args.out) / name
    result = run_offline(spec, out, progress=False, run_id=name)
    return out / "checkpoint.pt", [(it, float(m["overall"]["iou"])) for it, m in result.evaluations]


def mean_sd(values: list[float]) -> list[float]:
    return [statistics.mean(values), statistics.stdev(values) if len(values) > 1 else math.nan]


def measure(args) -> dict:
    import torch

    torch.set_num_threads(args.threads)
    every = reduce(math.gcd, args.at)
    units = []
    for seed in args.seeds:
        started = time.perf_counter()
        source_ckpt, source_evals = train_one(f"source-{args.source}-s{seed}", rig_of(args.source, seed, args),
                                              args.source_labeled, args.source_iterations, seed, args)
        target = rig_of(args.target, seed, args)
        curves = {}
        for kind, init in (("scratch", None), ("warm", str(source_ckpt))):
            _, evals = train_one(f"{kind}-{args.target}-s{seed}", target, args.labeled, max(args.at), seed, args,
                                 init=init, eval_interval=every)
            curves[kind] = {str(it): iou for it, iou in evals if it in args.at}
        units.append({"seed": seed, "source_iou": source_evals[-1][1] if source_evals else None, **curves,
                      "seconds": time.perf_counter() - started})
        print(f"seed {seed}: source IoU {units[-1]['source_iou']}, scratch {curves['scratch']}, warm {curves['warm']}",
              file=sys.stderr, flush=True)
    summary = {}
    for k in map(str, args.at):
        scratch = [u["scratch"][k] for u in units]
        warm = [u["warm"][k] for u in units]
        summary[k] = {"scratch": mean_sd(scratch), "warm": mean_sd(warm),
                      "warm_minus_scratch": mean_sd([w - s for w, s in zip(warm, scratch)])}
    return {"units": units, "summary": summary}


def table(args, results: dict) -> list[str]:
    def cell(pair, sign=""):
        mean, sd = pair
        return f"{mean:{sign}.3f}" + ("" if math.isnan(sd) else f" ± {sd:.3f}")

    lines = [f"| iterations | scratch IoU | warm IoU (from {args.source}) | warm - scratch |", "|---|---|---|---|"]
    for k, row in results["summary"].items():
        lines.append(f"| {k} | {cell(row['scratch'])} | {cell(row['warm'])} | {cell(row['warm_minus_scratch'], '+')} |")
    return lines


def write_doc(path: Path, lines: list[str]) -> None:
    """Rewrite the marked section of ``path`` (created with the markers if absent)."""
    text = path.read_text() if path.exists() else f"# Warm start\n\n{BEGIN}\n{END}\n"
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{path}: no {BEGIN} ... {END} section to rewrite")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    path.write_text(head + BEGIN + "\n" + "\n".join(lines) + "\n" + END + tail)


def main(argv=None) -> int:
    args = parse_args(argv)
    command = "benchmarks/warm_start.py " + " ".join(argv if argv is not None else sys.argv[1:])
    started = time.perf_counter()
    results = measure(args)
    settings = {k: getattr(args, k) for k in ("source", "target", "seeds", "at", "source_iterations", "source_labeled",
                                              "labeled", "method", "preset", "size", "lr", "threads", "smoke")}
    lines = table(args, results)
    print("\n".join(lines))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps({"command": command, "settings": settings, **results,
                                           "seconds": time.perf_counter() - started}, indent=2) + "\n")
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    write_doc(Path(args.doc), [f"Measured {stamp}: `OMP_NUM_THREADS={args.threads} .venv/bin/python {command}` "
                               f"({len(args.seeds)} seeds {', '.join(map(str, args.seeds))}; mean ± sd over seeds; "
                               f"{args.method}, {args.labeled} labeled views on {args.target}, the source "
                               f"{args.source} at {args.source_labeled} labeled views and {args.source_iterations} "
                               "iterations).", "", *lines])
    return 0


if __name__ == "__main__":
    sys.exit(main())
