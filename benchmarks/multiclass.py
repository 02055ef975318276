"""cross vs no_aug on rigs of several subjects that occlude each other (docs/multiclass.md).

    OMP_NUM_THREADS=1 nice -n 15 .venv/bin/python benchmarks/multiclass.py --jobs 2

The held-out two- and three-subject synthetic families of docs/regimes.md ("Several classes":
``pair24``, ``trio24``), 3 seeds each, one ``crossview compare`` grid per (family, seed): no_aug
and cross at 2 labeled views (drawn from half of the cameras, every other camera evaluated),
``--preset small --size 96 --iterations 600 --lr 3e-3``, everything else the spec's defaults.
Prints, per family and method, the mean IoU over the classes and each class's IoU (mean ± sd over
the seeds) and cross - no_aug, and writes benchmarks/results/multiclass.json (``--results``).
Finished runs in ``--out`` are kept, so an interrupted measurement resumes.

``--side tuning`` runs the families' tuning seeds instead (what may inform a choice); the script
refuses a seed of the other side. ``--smoke``: a few seconds, for the test suite (6 cameras at
64x48, preset tiny at 32 px, 3 iterations, one seed per family): it checks the plumbing, never
a number.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

# docs/regimes.md, "Several classes": the families and their split.
FAMILIES = {
    "pair24": dict(rig="dome", cameras=24, zoom=1.5, subjects=2),
    "trio24": dict(rig="ring", cameras=24, zoom=1.5, subjects=3),
}
SPLIT = {"tuning": (0, 1, 2), "heldout": (100, 101, 102)}
METHODS = ("no_aug", "cross")
LABELED = 2
IMAGE_SIZE = (160, 120)
SMOKE = dict(cameras=6, image_size=(64, 48), preset="tiny", size=32, iterations=3)


def run_unit(family: str, seed: int, args) -> tuple[str, int, list[dict], float]:
    import torch

    torch.set_num_threads(1)
    from crossview.compare import run_grid
    from crossview.synth import make_scene
    from crossview.train.spec import ExperimentSpec

    started = time.perf_counter()
    settings = dict(FAMILIES[family])
    image_size = IMAGE_SIZE
    if args.smoke:
        settings["cameras"], image_size = SMOKE["cameras"], SMOKE["image_size"]
    rig = Path(args.out) / "rigs" / f"{family}-s{seed}"
    if not (rig / "rig.json").exists():
        make_scene(frames=1, size=image_size, seed=seed, **settings).write(rig, force=True)
    base = ExperimentSpec(rig=str(rig), labeled_count=1, preset=args.preset, input_size=args.size,
                          iterations=args.iterations, lr=args.lr, seed=seed, device="cpu", record_views=0,
                          eval_interval=args.iterations)
    rows = run_grid(base, METHODS, [LABELED], Path(args.out) / f"{family}-s{seed}", pool="half", progress=False,
                    log=lambda s: print(f"{family} s{seed}: {s}", file=sys.stderr, flush=True))
    return family, seed, rows, time.perf_counter() - started


def mean_sd(values: list[float]) -> dict:
    return {"mean": statistics.mean(values), "sd": statistics.stdev(values) if len(values) > 1 else None,
            "values": values}


def summarise(results: dict) -> dict:
    """Per family: each method's mean IoU and per-class IoU, and cross - no_aug, over the seeds."""
    out: dict = {}
    for family in sorted({f for f, _ in results}):
        seeds = sorted(s for f, s in results if f == family)
        by = {s: {r["method"]: r for r in results[(family, s)]} for s in seeds}
        keys = ["iou"] + [k for k in by[seeds[0]]["no_aug"] if k.startswith("iou/")]
        summary = {m: {k: mean_sd([by[s][m][k] for s in seeds]) for k in keys} for m in METHODS}
        summary["cross - no_aug"] = {k: mean_sd([by[s]["cross"][k] - by[s]["no_aug"][k] for s in seeds])
                                     for k in keys}
        out[family] = {"seeds": seeds, "keys": keys, **summary}
    return out


def table(summary: dict) -> list[str]:
    def cell(v: dict) -> str:
        return f"{v['mean']:+.3f}" if v["sd"] is None else f"{v['mean']:.3f} ± {v['sd']:.3f}"

    lines = []
    for family, fam in summary.items():
        head = f"| {family} (seeds {', '.join(map(str, fam['seeds']))}, L{LABELED}) | " + \
            " | ".join("mean IoU" if k == "iou" else k[4:] for k in fam["keys"]) + " |"
        lines += [head, "|" + "---|" * (len(fam["keys"]) + 1)]
        for row in (*METHODS, "cross - no_aug"):
            lines.append(f"| {row} | " + " | ".join(cell(fam[row][k]) for k in fam["keys"]) + " |")
        lines.append("")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--side", choices=tuple(SPLIT), default="heldout")
    parser.add_argument("--families", default=",".join(FAMILIES), help="comma list (default: both)")
    parser.add_argument("--seeds", default=None, help="comma list (default: every seed of the side)")
    parser.add_argument("--jobs", type=int, default=1, help="processes of one torch thread (at most 2)")
    parser.add_argument("--out", default="runs/multiclass")
    parser.add_argument("--results", default=str(REPO / "benchmarks" / "results" / "multiclass.json"))
    parser.add_argument("--smoke", action="store_true", help="seconds: the plumbing only (the test suite's form)")
    args = parser.parse_args(argv)
    families = [f for f in args.families.split(",") if f]
    unknown = [f for f in families if f not in FAMILIES]
    if unknown:
        parser.error(f"--families: {unknown} are not families of docs/regimes.md's 'Several classes'")
    seeds = [int(s) for s in args.seeds.split(",")] if args.seeds else list(SPLIT[args.side])
    wrong = [s for s in seeds if s not in SPLIT[args.side]]
    if wrong:
        parser.error(f"--side {args.side}: seeds {wrong} belong to the other side of docs/regimes.md's split")
    if not 1 <= args.jobs <= 2:
        parser.error("--jobs: 1 or 2 (the machine is shared)")
    args.preset, args.size, args.iterations, args.lr = "small", 96, 600, 3e-3
    if args.smoke:
        args.preset, args.size, args.iterations = SMOKE["preset"], SMOKE["size"], SMOKE["iterations"]
        seeds = seeds[:1]

    started = time.perf_counter()
    results, seconds = {}, {}
    units = [(f, s) for f in families for s in seeds]
    if args.jobs == 1:
        done = [run_unit(f, s, args) for f, s in units]
    else:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            done = [future.result() for future in as_completed([pool.submit(run_unit, f, s, args) for f, s in units])]
    for family, seed, rows, took in done:
        results[(family, seed)] = rows
        seconds[f"{family}-s{seed}"] = took
    summary = summarise(results)
    print("\n".join(table(summary)))
    path = Path(args.results)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({
        "command": " ".join(sys.argv), "side": args.side, "smoke": args.smoke, "labeled": LABELED,
        "settings": {"preset": args.preset, "input_size": args.size, "iterations": args.iterations, "lr": args.lr,
                     "families": {f: FAMILIES[f] for f in families}},
        "summary": summary, "seconds": seconds, "wall_seconds": time.perf_counter() - started,
        "runs": {f"{f}-s{s}": rows for (f, s), rows in results.items()}}, indent=1))
    print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
