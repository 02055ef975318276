"""no_aug / prior / cross on the rig families of issue 11's regime (docs/regimes.md).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/reproduction/regime.py --side tuning --seeds 0 --out runs/regime

Each (family, seed) is one unit: its rig folder (``crossview synth`` with the family's settings,
or a Middlebury ring), then a ``crossview compare`` grid (methods x labeled counts, labels from
half of the cameras, every other camera evaluated) with ``--preset small --size 96 --iterations
600 --lr 3e-3``. Units run in ``--jobs`` processes of one torch thread each (the machine is
shared: at most 2). Finished runs are kept, so an interrupted measurement resumes. Prints one
row per (family, seed, labeled count) and the mean and spread over seeds; writes
OUT/regime.json.

``--side`` is the split of docs/regimes.md: ``tuning`` may inform a choice, ``heldout`` only
reports; the script refuses seeds and families of the other side.

``--spec-set KEY=VALUE`` (repeatable) sets a spec field of every run, for a candidate default:
``transfer_robust=1``, ``lambda_s=0.1``, ``cross_supervision.labeled_per_triplet=2``. VALUE is read
as JSON where it parses (numbers, true, null), else as a string. A run whose spec differs is
trained again, so give each setting its own ``--out``; a setting that leaves ``no_aug`` alone
(every L_S and prior field) can run ``--methods prior,cross`` beside the default's ``no_aug``.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

# docs/regimes.md, "Families".
FAMILIES = {
    "dome48": dict(rig="dome", cameras=48, zoom=2.5),
    "ring48": dict(rig="ring", cameras=48, zoom=2.5),
    "dome16": dict(rig="dome", cameras=16, zoom=2.5),
    "handheld32": dict(rig="handheld", cameras=32, zoom=2.0, calib_noise=1.0, corrupt_masks=3),
    "dome64": dict(rig="dome", cameras=64, zoom=3.0),
    "ring32": dict(rig="ring", cameras=32, zoom=2.0),
    "dino": dict(middlebury="dinoSparseRing"),
    "temple": dict(middlebury="templeSparseRing"),
}
# docs/regimes.md, "Split": each side's seeds of each family. A seed is the scene's seed and the
# run's (on dino and temple, whose scene is fixed, the labeled draw's and the run's).
SPLIT = {
    "tuning": {"dome48": (0, 1, 2), "ring48": (0, 1, 2), "dome16": (0, 1, 2), "handheld32": (0, 1, 2),
               # Moved here 2026-12-19: candidate 1's dino draws (100-102) inform candidate 2.
               "dino": (0, 1, 2, 100, 101, 102)},
    "heldout": {"dome48": (100, 101, 102), "ring48": (100, 101, 102), "dome16": (100, 101, 102),
                "handheld32": (100, 101, 102), "dome64": (100, 101, 102), "ring32": (100, 101, 102),
                "dino": (103, 104, 105), "temple": (100, 101, 102)},
}
TUNING = {"families": tuple(SPLIT["tuning"])}
HELDOUT = {"families": tuple(SPLIT["heldout"])}


def seeds_of(side: str, family: str) -> tuple[int, ...]:
    """The seeds of ``family`` on ``side`` ("tuning" or "heldout"); none where it has no such side."""
    return SPLIT[side].get(family, ())


def wrong_side(side: str, families, seeds=None) -> list:
    """The families, and ``(family, seed)`` pairs, of ``families`` x ``seeds`` that are not on
    ``side`` (seeds None: each family's own seeds of the side, always right)."""
    wrong: list = [f for f in families if f not in SPLIT[side]]
    if seeds is not None:
        wrong += [(f, s) for f in families if f in SPLIT[side] for s in seeds if s not in seeds_of(side, f)]
    return wrong
IMAGE_SIZE = (160, 120)
SHARED_DATA = Path(os.environ.get("CROSSVIEW_SHARED_DATA", "/work/shared/data"))


def make_rig(family: str, seed: int, out: Path) -> tuple[Path, str]:
    """The unit's rig folder and its label pool (compare's --label-pool)."""
    settings = FAMILIES[family]
    folder = out / "rigs" / (family if "middlebury" in settings else f"{family}-s{seed}")
    if "middlebury" in settings:
        from crossview.datasets.middlebury import load_ring, write_rig_folder

        ring = load_ring(SHARED_DATA / "middlebury" / settings["middlebury"]).resized(IMAGE_SIZE)
        if not (folder / "rig.json").exists():
            # Masks only for the good views: the others are unlabeled images, never evaluated.
            write_rig_folder(ring, folder, cameras=list(ring.good))
        return folder, ",".join(ring.good)
    if not (folder / "rig.json").exists():
        from crossview.synth import make_scene

        make_scene(frames=1, size=IMAGE_SIZE, seed=seed, **settings).write(folder, force=True)
    return folder, "half"


def spec_overrides(items: list[str]) -> dict:
    """``--spec-set`` items as ExperimentSpec fields; ``a.b=v`` sets field b of the sub-object a."""
    out: dict = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--spec-set {item!r}: expected KEY=VALUE")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        head, _, field = key.partition(".")
        if field:
            out.setdefault(head, {})[field] = value
        else:
            out[head] = value
    return out


def run_unit(family: str, seed: int, args) -> tuple[str, int, list[dict], float]:
    import torch

    torch.set_num_threads(args.threads)
    from crossview.compare import run_grid
    from crossview.train.spec import ExperimentSpec

    started = time.perf_counter()
    rig, pool = make_rig(family, seed, Path(args.out))
    counts = args.labeled_real if "middlebury" in FAMILIES[family] else args.labeled
    base = ExperimentSpec(rig=str(rig), labeled_count=1, preset="small", input_size=args.size,
                          iterations=args.iterations, lr=args.lr, seed=seed, device="cpu", record_views=0,
                          eval_interval=args.iterations, **args.spec_set)
    rows = run_grid(base, args.methods, counts, Path(args.out) / f"{family}-s{seed}", pool=pool,
                    progress=False, log=lambda s: print(f"{family} s{seed}: {s}", file=sys.stderr, flush=True))
    return family, seed, rows, time.perf_counter() - started


def summary_lines(results: dict, methods) -> list[str]:
    head = f"| family | seed | labeled | " + " | ".join(f"{m} IoU" for m in methods)
    head += " | cross - no_aug | prior - no_aug |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    grouped: dict[tuple[str, int], dict[int, list[dict]]] = {}
    for (family, seed), rows in sorted(results.items()):
        for count in sorted({r["labeled"] for r in rows}):
            by = {r["method"]: r["iou"] for r in rows if r["labeled"] == count}
            grouped.setdefault((family, count), {})[seed] = by
            gains = [f"{by['cross'] - by['no_aug']:+.3f}" if {"cross", "no_aug"} <= set(by) else "-",
                     f"{by['prior'] - by['no_aug']:+.3f}" if {"prior", "no_aug"} <= set(by) else "-"]
            lines.append(f"| {family} | {seed} | {count} | " + " | ".join(
                f"{by[m]:.3f}" if m in by else "-" for m in methods) + " | " + " | ".join(gains) + " |")
    for (family, count), seeds in sorted(grouped.items()):
        if len(seeds) < 2:
            continue
        cells = []
        for m in methods:
            values = [v[m] for v in seeds.values() if m in v]
            cells.append(f"{statistics.mean(values):.3f} ± {statistics.stdev(values):.3f}" if len(values) > 1 else "-")
        lines.append(f"| {family} | mean ± sd of {len(seeds)} | {count} | " + " | ".join(cells) + " | | |")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--side", choices=("tuning", "heldout"), required=True)
    parser.add_argument("--families", default=None, help="comma list (default: every family of the side)")
    parser.add_argument("--seeds", default=None, help="comma list (default: every seed of the side)")
    parser.add_argument("--methods", default="no_aug,prior,cross")
    parser.add_argument("--labeled", default="2,5", help="labeled counts on synthetic families")
    parser.add_argument("--labeled-real", default="2,3", help="labeled counts on dino and temple")
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--iterations", type=int, default=600)
    parser.add_argument("--lr", type=float, default=3e-3)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--spec-set", action="append", default=[], metavar="KEY=VALUE",
                        help="a spec field of every run (repeatable), e.g. transfer_robust=1")
    parser.add_argument("--out", default="runs/regime")
    args = parser.parse_args(argv)
    families = args.families.split(",") if args.families else list(SPLIT[args.side])
    seeds = [int(s) for s in args.seeds.split(",")] if args.seeds else None
    wrong = wrong_side(args.side, families, seeds)
    if wrong:
        parser.error(f"--side {args.side}: {wrong} belong to the other side of docs/regimes.md's split")
    if args.jobs > 2:
        parser.error("--jobs: at most 2 (the machine is shared)")
    from crossview.train.spec import ExperimentSpec, SpecError

    try:
        args.spec_set = spec_overrides(args.spec_set)
        ExperimentSpec(rig="x", labeled_count=1, **args.spec_set)  # a bad field fails here, not in a worker
    except (ValueError, SpecError) as exc:
        parser.error(f"--spec-set: {exc}")
    args.methods = args.methods.split(",")
    args.labeled = [int(k) for k in args.labeled.split(",")]
    args.labeled_real = [int(k) for k in args.labeled_real.split(",")]

    started = time.perf_counter()
    results, seconds = {}, {}
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(run_unit, f, s, args) for f in families for s in (seeds or seeds_of(args.side, f))]
        for future in as_completed(futures):
            family, seed, rows, took = future.result()
            results[(family, seed)] = rows
            seconds[f"{family}-s{seed}"] = took
            print(f"done {family} s{seed} in {took:.0f} s", file=sys.stderr, flush=True)
    lines = summary_lines(results, args.methods)
    print("\n".join(lines))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "regime.json").write_text(json.dumps({
        "side": args.side, "command": " ".join(sys.argv), "settings": {k: v for k, v in vars(args).items()},
        "seconds": seconds, "wall_seconds": time.perf_counter() - started,
        "runs": {f"{f}-s{s}": rows for (f, s), rows in results.items()}}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
