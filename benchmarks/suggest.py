"""Suggested against random labels: from 2 labeled views, add 3 by ``crossview suggest`` or at random.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/suggest.py --out runs/suggest            # held-out side
    .venv/bin/python benchmarks/suggest.py --smoke --out /tmp/suggest-smoke               # seconds: the suite's test

The protocol is docs/suggest.md "Measured: suggested against random labels" (units, candidate
pool, evaluation cameras, arms, seeds); the families and the held-out split are
benchmarks/reproduction/regime.py's (docs/regimes.md; the script refuses the tuning side's seeds
unless ``--side tuning``). Runs of a unit run in order (base, then each arm's methods, ``no_aug``
before ``cross``), units in ``--jobs`` processes of one torch thread; finished runs are kept, so
an interrupted measurement resumes. Prints one row per unit and method and the mean ± sd of the
gain (suggested - random) per family; writes OUT/suggest.json after every unit.
"""
from __future__ import annotations

import argparse
import json
import random
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks" / "reproduction"))

import regime  # noqa: E402  (the families, their rigs, the split)

ORDER = ("dome16", "dino", "temple", "ring32", "handheld32", "dome48", "ring48", "dome64")
ADDED = 3
DRAWS = 2


def pools(family: str, rig: Path) -> tuple[list[str], list[str]]:
    """(candidate pool, evaluation cameras) of a unit (docs/suggest.md, step 1)."""
    from crossview.formats.rig_folder import RigFolder

    folder = RigFolder.open(rig)
    names = folder.rig.names
    if "middlebury" in regime.FAMILIES.get(family, {}):
        good = [n for n in names if any(folder.read_mask(n, f) is not None for f in folder.frames())]
        return good[::2], good[1::2]
    return names[::2], names[1::2]


def smoke_rig(out: Path) -> Path:
    from crossview.synth import make_scene

    folder = out / "rigs" / "smoke"
    if not (folder / "rig.json").exists():
        make_scene(rig="ring", cameras=12, frames=1, size=(48, 36), seed=0).write(folder, force=True)
    return folder


def train_arm(spec, folder: Path) -> dict:
    from crossview.compare import _finished_with
    from crossview.train.offline import run_offline

    if not _finished_with(folder, spec):
        run_offline(spec, folder, progress=False)
    return json.loads((folder / "result.json").read_text())


def eval_iou(result: dict, cameras: list[str]) -> float:
    per = result["per_camera"]
    return statistics.mean(per[c]["iou"] for c in cameras)


def run_unit(family: str, seed: int, args) -> dict:
    import torch

    torch.set_num_threads(1)
    from crossview.suggest import suggest_views
    from crossview.train.checkpoint import load_checkpoint
    from crossview.train.spec import ExperimentSpec

    out = Path(args.out)
    rig = smoke_rig(out) if args.smoke else regime.make_rig(family, seed, out)[0]
    pool, evaluated = pools(family, rig)
    labeled = pool[:]
    random.Random(seed).shuffle(labeled)  # compare's draw (resolve_labeled_cameras), nested
    labeled = sorted(labeled[:2], key=pool.index)
    rest = [c for c in pool if c not in labeled]
    unit = out / f"{family}-s{seed}"

    def spec(method: str, cameras: list[str]):
        return ExperimentSpec(rig=str(rig), labeled_cameras=cameras, method=method, preset="small",
                              input_size=args.size, iterations=args.iterations, lr=args.lr, seed=seed, device="cpu",
                              record_views=0, eval_interval=args.iterations, checkpoint_interval=args.iterations)

    started = time.perf_counter()
    train_arm(spec("no_aug", labeled), unit / "base")
    chosen = suggest_views(load_checkpoint(unit / "base" / "checkpoint.pt"), rig, count=ADDED, candidates=rest)
    arms = {"suggested": sorted({s.camera for s in chosen}, key=pool.index)}
    for r in range(DRAWS):
        arms[f"random{r}"] = sorted(random.Random(seed * 1000 + 500 + r).sample(rest, ADDED), key=pool.index)
    rows = []
    for method in args.methods:
        for arm, added in arms.items():
            result = train_arm(spec(method, sorted(labeled + added, key=pool.index)), unit / f"{arm}-{method}")
            rows.append({"method": method, "arm": arm, "added": added, "iou": eval_iou(result, evaluated)})
    return {"family": family, "seed": seed, "labeled": labeled, "evaluated": evaluated, "rows": rows,
            "suggestions": [s.as_dict() for s in chosen], "seconds": time.perf_counter() - started}


def collect(out: Path) -> list[dict]:
    """Every unit folder under ``out`` as far as it trained (``--collect``: a partial measurement's
    report, without training anything): the arms whose result.json exists."""
    units = []
    for unit in sorted(p for p in out.iterdir() if p.is_dir() and "-s" in p.name and p.name != "rigs"):
        family, _, seed = unit.name.rpartition("-s")
        rig = out / "rigs" / (family if "middlebury" in regime.FAMILIES.get(family, {}) or family == "smoke"
                              else unit.name)
        if not (rig / "rig.json").exists():
            continue
        _, evaluated = pools(family, rig)
        rows = []
        for arm_dir in sorted(unit.glob("*-*")):
            arm, _, method = arm_dir.name.rpartition("-")
            if (arm_dir / "result.json").exists():
                result = json.loads((arm_dir / "result.json").read_text())
                rows.append({"method": method, "arm": arm, "added": result["labeled_cameras"],
                             "iou": eval_iou(result, evaluated)})
        units.append({"family": family, "seed": int(seed), "evaluated": evaluated, "rows": rows})
    return units


def gains(unit: dict) -> dict[str, float]:
    """Per method: IoU(suggested) - mean over draws of IoU(random)."""
    out = {}
    for method in sorted({r["method"] for r in unit["rows"]}):
        by = {r["arm"]: r["iou"] for r in unit["rows"] if r["method"] == method}
        randoms = [v for k, v in by.items() if k.startswith("random")]
        if "suggested" in by and randoms:
            out[method] = by["suggested"] - statistics.mean(randoms)
    return out


def report(units: list[dict]) -> list[str]:
    lines = ["| family | seed | method | suggested IoU | random IoU (each draw) | gain |", "|---|---|---|---|---|---|"]
    for u in sorted(units, key=lambda u: (ORDER.index(u["family"]) if u["family"] in ORDER else 99, u["seed"])):
        g = gains(u)
        for method in g:
            by = {r["arm"]: r["iou"] for r in u["rows"] if r["method"] == method}
            draws = ", ".join(f"{v:.3f}" for k, v in sorted(by.items()) if k.startswith("random"))
            if len([k for k in by if k.startswith("random")]) < DRAWS:
                draws += " (1 of 2 draws)"
            lines.append(f"| {u['family']} | {u['seed']} | {method} | {by['suggested']:.3f} | {draws} | "
                         f"{g[method]:+.3f} |")
    lines += ["", "| family | method | units | gain mean ± sd |", "|---|---|---|---|"]
    families = sorted({u["family"] for u in units}, key=lambda f: ORDER.index(f) if f in ORDER else 99)
    for family in families:
        for method in ("no_aug", "cross"):
            values = [gains(u)[method] for u in units if u["family"] == family and method in gains(u)]
            if values:
                sd = f"{statistics.stdev(values):.3f}" if len(values) > 1 else "-"
                lines.append(f"| {family} | {method} | {len(values)} | {statistics.mean(values):+.3f} ± {sd} |")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--side", choices=("heldout", "tuning"), default="heldout")
    parser.add_argument("--families", default=None, help="comma list (default: every family of the side)")
    parser.add_argument("--seeds", default=None, help="comma list (default: each family's seeds of the side)")
    parser.add_argument("--methods", default="no_aug,cross")
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--iterations", type=int, default=600)
    parser.add_argument("--lr", type=float, default=3e-3)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--smoke", action="store_true", help="one tiny synthetic unit, a few iterations (seconds)")
    parser.add_argument("--collect", action="store_true",
                        help="train nothing: report the arms already trained under --out (a partial measurement)")
    parser.add_argument("--out", default="runs/suggest")
    args = parser.parse_args(argv)
    if args.collect:
        print("\n".join(report(collect(Path(args.out)))))
        return 0
    args.methods = args.methods.split(",")
    if args.jobs > 2:
        parser.error("--jobs: at most 2 (the machine is shared)")
    if args.smoke:
        units = [("smoke", 0)]
        args.size, args.iterations, args.jobs = 32, 3, 1
    else:
        families = args.families.split(",") if args.families else [f for f in ORDER if f in regime.SPLIT[args.side]]
        seeds = [int(s) for s in args.seeds.split(",")] if args.seeds else None
        wrong = regime.wrong_side(args.side, families, seeds)
        if wrong:
            parser.error(f"--side {args.side}: {wrong} belong to the other side of docs/regimes.md's split")
        units = [(f, s) for f in families for s in (seeds or regime.seeds_of(args.side, f))]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started, done = time.perf_counter(), []

    def write() -> None:
        (out / "suggest.json").write_text(json.dumps({
            "side": "smoke" if args.smoke else args.side, "command": " ".join(sys.argv),
            "settings": {k: v for k, v in vars(args).items()}, "wall_seconds": time.perf_counter() - started,
            "units": done}, indent=1))

    if args.jobs == 1:
        for f, s in units:
            done.append(run_unit(f, s, args))
            write()
    else:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            futures = [pool.submit(run_unit, f, s, args) for f, s in units]
            for future in as_completed(futures):
                unit = future.result()
                done.append(unit)
                print(f"done {unit['family']} s{unit['seed']} in {unit['seconds']:.0f} s", file=sys.stderr, flush=True)
                write()
    write()
    print("\n".join(report(done)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
