"""Reproduce the paper's Table 1 protocol on synthetic rigs, and issue 11's held-out families.

    .venv/bin/python benchmarks/reproduction/reproduce.py --out runs/reproduce [--draws 2] [--doc docs/reproduction.md]
    .venv/bin/python benchmarks/reproduction/reproduce.py --dry-run        # the units and specs, no training

Table 1 part (``--rigs``): for each rig kind (dome, ring, handheld with calibration noise) and
each seed of ``--seeds``, a `crossview synth` rig of 16 cameras x 20 frames written with that
seed; labeled views 2 / 5 / 8 (2 / 5 / 7 on handheld, as the paper's Social) drawn (nested) from
half of the cameras, as the paper annotated half; ``--figure`` draws Fig. acc from them; methods no_aug / prior / cross; evaluation on every camera that is not labeled.
Held-out part (``--families``): the held-out families of docs/regimes.md (many cameras, one
frame, subjects on the border, a noisy handheld rig, the Middlebury dino and temple), their rigs
made by benchmarks/reproduction/regime.py (``make_rig``; its split: seeds of the tuning side
are refused), labeled 2 / 5 (2 / 3 on dino and temple) from half of the cameras (the good views
on the Middlebury rings).

One unit is one (rig, seed, labeled draw): the scene's seed is the seed, the run's seed (the
labeled draw and the initialisation) is ``seed + DRAW_STRIDE * draw`` for ``draw < --draws``
(draw 0: the seed itself, as docs/regimes.md defines it). Every cell is reported as the mean and
sample standard deviation over its units, and so is each method's gain over no_aug (paired by
unit). Every run has the same spec: the spec's defaults, except the training budget below and
``--set`` (one setting for every rig; there is no per-rig setting).

The units run in ``--jobs`` worker processes of ``--threads`` torch threads each. Prints the
tables, seconds per iteration of each method, the share of a cross iteration spent in shape
transfer, and the checks the issue asks for (PASS / FAIL as measured); writes OUT/reproduce.json
and, with --doc, the markdown report. Finished runs are kept, so an interrupted reproduction
resumes where it stopped.
"""
from __future__ import annotations

import argparse
import json
import platform
import shlex
import statistics
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import regime  # noqa: E402  (benchmarks/reproduction/regime.py: the families, their rigs, the split)
from crossview.compare import METHOD_NAMES, format_table, run_grid  # noqa: E402
from crossview.train.spec import ExperimentSpec  # noqa: E402

RIG_KINDS = {"dome": {}, "ring": {}, "handheld": {"calib_noise": 1.0}}
# A unit's run seed is seed + DRAW_STRIDE * draw: no draw of one seed is another seed's draw 0.
DRAW_STRIDE = 1000


def cpu_name() -> str:
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def make_rig(kind: str, out: Path, args, seed: int) -> Path:
    from crossview.synth import make_scene

    folder = out / "rigs" / kind
    if not (folder / "rig.json").exists():
        w, h = (int(v) for v in args.image_size.split("x"))
        make_scene(rig=kind, cameras=args.cameras, frames=args.frames, size=(w, h), seed=seed,
                   **RIG_KINDS[kind]).write(folder, force=True)
    return folder


def base_spec(rig: Path, args, seed: int) -> ExperimentSpec:
    """The spec every run of a unit starts from (compare sets method and labels): one for all rigs."""
    fields = dict(rig=str(rig), labeled_count=1, preset=args.preset, input_size=args.size,
                  iterations=args.iterations, lr=args.lr, eval_interval=args.iterations,
                  log_interval=max(1, args.iterations // 5), checkpoint_interval=args.iterations, seed=seed,
                  device=args.device, record_views=0)
    return ExperimentSpec(**{**fields, **spec_settings(args.set)})


def spec_settings(pairs: list[str]) -> dict:
    """``--set FIELD=VALUE`` (repeatable): any other spec field; VALUE is read as JSON, else as text."""
    fields = {}
    for pair in pairs:
        name, sep, text = pair.partition("=")
        if not sep or not name:
            raise SystemExit(f"--set: expected FIELD=VALUE, got {pair!r}")
        try:
            fields[name] = json.loads(text)
        except json.JSONDecodeError:
            fields[name] = text
    return fields


Unit = tuple[str, int, int]  # (rig kind or family, seed, draw)


def unit_name(unit: Unit) -> str:
    rig, seed, draw = unit
    return f"{rig}-s{seed}" + (f"-d{draw}" if draw else "")


def is_real(rig: str) -> bool:
    return "middlebury" in regime.FAMILIES.get(rig, {})


def unit_setup(unit: Unit, args) -> tuple[Path, str, list[int], Path]:
    """(rig folder, label pool, labeled counts, grid folder) of a unit; writes its rig if missing."""
    rig, seed, draw = unit
    out = Path(args.out)
    if rig in RIG_KINDS:
        folder = make_rig(rig, out / f"seed{seed}", args, seed)
        grid = out / f"seed{seed}" / (rig + (f"-d{draw}" if draw else ""))
        return folder, "half", rig_counts(rig, args), grid
    folder, pool = regime.make_rig(rig, seed, out)
    return folder, pool, args.labeled_real if is_real(rig) else args.labeled_families, out / unit_name(unit)


def finished_counts(base: ExperimentSpec, methods: list[str], counts: list[int], grid: Path, pool: str) -> list[int]:
    """The labeled counts of a unit whose every method has a finished run of exactly its spec."""
    from crossview.compare import _finished_with, grid_specs, label_pool
    from crossview.formats.rig_folder import RigFolder

    names = RigFolder.open(base.rig).rig.names
    specs = grid_specs(base, names, methods, counts, label_pool(names, pool))
    return [k for k in counts if all(_finished_with(grid / s.name, s) for s in specs if len(s.labeled_cameras) == k)]


def run_unit(unit: Unit, args) -> tuple[Unit, list[dict]]:
    """One unit's grid (methods x labeled counts), in a worker process. With ``--finished-only``
    nothing is trained: only the counts whose runs all finished are read (none: an empty list)."""
    import torch

    torch.set_num_threads(args.threads)
    rig, seed, draw = unit
    log = lambda s: print(f"  [{unit_name(unit)}] {s}", flush=True)  # noqa: E731
    if args.finished_only and not is_real(rig) and not regime_rig_exists(unit, args):
        return unit, []  # its rig was never written: nothing of it was trained
    folder, pool, counts, grid = unit_setup(unit, args)
    base = base_spec(folder, args, seed + DRAW_STRIDE * draw)
    if args.finished_only:
        counts = finished_counts(base, args.methods, counts, grid, pool)
        if not counts:
            return unit, []
        log = lambda s: None  # noqa: E731  (every run is kept; nothing to say)
    rows = run_grid(base, args.methods, counts, grid, pool=pool, progress=False, log=log)
    return unit, rows


def regime_rig_exists(unit: Unit, args) -> bool:
    rig, seed, _ = unit
    out = Path(args.out)
    folder = make_rig_folder(rig, seed, out)
    return (folder / "rig.json").exists()


def make_rig_folder(rig: str, seed: int, out: Path) -> Path:
    """Where a unit's rig folder is (or would be) written, without writing it."""
    if rig in RIG_KINDS:
        return out / f"seed{seed}" / "rigs" / rig
    return out / "rigs" / f"{rig}-s{seed}"


def mean_rows(units: dict[Unit, list[dict]]) -> list[dict]:
    """Rows of the mean over units per (method, labeled), with the spread (sample std) and values,
    and each method's gain over no_aug paired by unit (``gain``, ``gain_std``, ``gain_values``)."""
    cells: dict[tuple, list[dict]] = {}
    base: dict[tuple, float] = {}
    for unit, rows in units.items():
        for r in rows:
            cells.setdefault((r["method"], r["labeled"]), []).append(dict(r, unit=unit))
            if r["method"] == "no_aug":
                base[(unit, r["labeled"])] = r["iou"]
    out = []
    for (method, labeled), rs in cells.items():
        row = {"method": method, "labeled": labeled, "seeds": len(rs), "units": [unit_name(r["unit"]) for r in rs]}
        for key in ("iou", "pixel_acc", "iou_full", "pixel_acc_full"):
            vals = [r[key] for r in rs]
            row[key] = statistics.fmean(vals)
            row[f"{key}_std"] = statistics.stdev(vals) if len(vals) > 1 else 0.0
            row[f"{key}_values"] = vals
        gains = [r["iou"] - base[(r["unit"], labeled)] for r in rs if (r["unit"], labeled) in base]
        if gains and method != "no_aug":
            row.update(gain=statistics.fmean(gains), gain_std=statistics.stdev(gains) if len(gains) > 1 else 0.0,
                       gain_values=gains)
        out.append(row)
    return out


def checks(results: dict) -> list[tuple[str, bool, str]]:
    """The checks of the Table 1 rigs (as before) and issue 11's acceptance on the families."""
    out = []
    for kind, rows in results.items():
        cell = {(r["method"], r["labeled"]): r for r in rows}
        counts = sorted({r["labeled"] for r in rows})
        if kind in RIG_KINDS:
            if kind in ("dome", "ring") and ("cross", counts[0]) in cell and ("no_aug", counts[0]) in cell:
                gain = cell[("cross", counts[0])]["iou"] - cell[("no_aug", counts[0])]["iou"]
                out.append((f"{kind}: cross - no_aug IoU at {counts[0]} labeled >= 0.03", gain >= 0.03, f"{gain:+.3f}"))
            for k in counts:
                if ("cross", k) in cell and ("prior", k) in cell:
                    for key in ("iou", "pixel_acc"):
                        d = cell[("cross", k)][key] - cell[("prior", k)][key]
                        out.append((f"{kind}: cross >= prior, {key} at {k}", d >= 0, f"{d:+.3f}"))
            for m in {r["method"] for r in rows}:
                seq = [cell[(m, k)]["iou"] for k in counts if (m, k) in cell]
                grows = all(b >= a for a, b in zip(seq, seq[1:]))
                out.append((f"{kind}: {m} IoU grows with labeled views", grows, " -> ".join(f"{v:.3f}" for v in seq)))
            continue
        # Issue 11, acceptance: cross beats no_aug by 0.03 at 2 labeled views on every synthetic
        # family and is never below it by more than its spread; prior never below by more than
        # its spread; on dino and temple cross >= no_aug at 2 and 3.
        for k in counts:
            for m in ("cross", "prior"):
                r = cell.get((m, k))
                if r is None or "gain" not in r:
                    continue
                value = f"{r['gain']:+.3f} ± {r['gain_std']:.3f}"
                if is_real(kind) and m == "cross":
                    out.append((f"{kind}: cross >= no_aug at {k}", r["gain"] >= 0, value))
                elif not is_real(kind) and m == "cross" and k == 2:
                    out.append((f"{kind}: cross - no_aug >= 0.03 at 2", r["gain"] >= 0.03, value))
                if not (is_real(kind) and m == "cross"):
                    out.append((f"{kind}: {m} not below no_aug by more than its spread at {k}",
                                r["gain"] >= -r["gain_std"], value))
    return out


def cell_text(r: dict | None, key: str, spread: bool) -> str:
    if r is None:
        return "-"
    if spread and r.get("seeds", 1) > 1:
        return f"{r[key]:.3f} ± {r[key + '_std']:.3f}"
    return f"{r[key]:.3f}"


def kind_counts(results: dict, kinds: list[str]) -> dict[str, list[int]]:
    """Each Table 1 rig's own labeled counts (the handheld rig's differ: 2 / 5 / 7)."""
    return {k: sorted({r["labeled"] for r in results[k]}) for k in kinds}


def table_lines(results: dict, kinds: list[str], methods: list[str], spread: bool) -> list[str]:
    """Table 1's layout: one row per method, IoU then accuracy per (rig, labeled count)."""
    counts = kind_counts(results, kinds)
    columns = [(k, c) for k in kinds for c in counts[k]]
    head = "| Model | " + " | ".join(f"{k} IoU@{c}" for k, c in columns) + " | " + \
        " | ".join(f"{k} Acc@{c}" for k, c in columns) + " |"
    lines = [head, "|" + "---|" * (1 + 2 * len(columns))]
    for m in methods:
        vals = []
        for key in ("iou", "pixel_acc"):
            for k, c in columns:
                cell = {(r["method"], r["labeled"]): r for r in results[k]}
                vals.append(cell_text(cell.get((m, c)), key, spread))
        lines.append(f"| {METHOD_NAMES[m]} | " + " | ".join(vals) + " |")
    return lines


def family_lines(results: dict, families: list[str], methods: list[str]) -> list[str]:
    """One row per (family, labeled count): IoU of each method and the gains over no_aug."""
    others = [m for m in methods if m != "no_aug"]
    head = ("| family | labeled | units | " + " | ".join(f"{METHOD_NAMES[m]} IoU" for m in methods) + " | "
            + " | ".join(f"{m} - no_aug" for m in others) + " |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for family in families:
        cell = {(r["method"], r["labeled"]): r for r in results[family]}
        for k in sorted({r["labeled"] for r in results[family]}):
            units = max(r["seeds"] for r in results[family] if r["labeled"] == k)
            gains = [f"{cell[(m, k)]['gain']:+.3f} ± {cell[(m, k)]['gain_std']:.3f}"
                     if "gain" in cell.get((m, k), {}) else "-" for m in others]
            lines.append(f"| {family} | {k} | {units} | " + " | ".join(cell_text(cell.get((m, k)), "iou", True)
                                                                   for m in methods) + " | " + " | ".join(gains) + " |")
    return lines


def unit_lines(per_unit: dict[Unit, list[dict]], methods: list[str]) -> list[str]:
    """Every unit's IoU, one row per (unit, labeled count), with its labeled cameras."""
    lines = ["| unit | labeled | " + " | ".join(f"{METHOD_NAMES[m]} IoU" for m in methods) + " | labeled cameras |",
             "|" + "---|" * (3 + len(methods))]
    for unit, rows in per_unit.items():
        for k in sorted({r["labeled"] for r in rows}):
            cell = {r["method"]: r for r in rows if r["labeled"] == k}
            cams = next(iter(cell.values()))["labeled_cameras"]
            lines.append(f"| {unit_name(unit)} | {k} | " + " | ".join(cell_text(cell.get(m), "iou", False)
                                                                    for m in methods) + f" | {', '.join(cams)} |")
    return lines


def rig_counts(kind: str, args) -> list[int]:
    """A Table 1 rig's labeled counts: the handheld rig stands for the paper's Social, labeled up to 7."""
    return args.labeled_handheld if kind == "handheld" else args.labeled


def unit_counts(unit: Unit, args) -> list[int]:
    rig = unit[0]
    if rig in RIG_KINDS:
        return rig_counts(rig, args)
    return args.labeled_real if is_real(rig) else args.labeled_families


def markdown(results: dict, per_unit: dict, args, timing: dict, check_rows, command: str, wall: float,
             missing: list[str] = ()) -> str:
    kinds = [k for k in results if k in RIG_KINDS]
    families = [k for k in results if k not in RIG_KINDS]
    methods = [m for m in args.methods if any(r["method"] == m for k in results for r in results[k])]
    lines = ["# Reproduction: Table 1 and the held-out families", "",
             "Measured by:", "", f"    {command}", "",
             (f"Machine: {cpu_name()}, CPU only. Collected from finished runs (`--finished-only`: this command "
              "trained nothing; the runs were trained by the same command without it, docs/regime-results.md "
              "says when and how)." if args.finished_only else
              f"Machine: {cpu_name()}, CPU only; {args.jobs} worker processes of {args.threads} torch thread(s) each. "
              f"Wall time {wall / 60:.1f} min."),
             f"Settings, the same for every rig: the spec's defaults, with preset `{args.preset}`, input {args.size} px, "
             f"{args.iterations} iterations per run, lr {args.lr}"
             + "".join(f", {name} {value}" for name, value in spec_settings(args.set).items()) +
             f". Units: {args.draws} labeled draw(s) per seed (run seed = seed + {DRAW_STRIDE} x draw). "
             "Cells: mean ± sample standard deviation over units; gains over no_aug paired by unit.", ""]
    if missing:
        lines += [f"**Not measured yet** (a reproduction stopped for time; this report holds the finished cells "
                  f"only, `--finished-only`): {', '.join(missing)}.", ""]
    if kinds:
        lines += [f"Table 1 rigs: {args.cameras} cameras x {args.frames} frames at {args.image_size}, seeds "
                  f"{', '.join(map(str, args.seeds))}; labeled views drawn (nested) from half of the cameras; "
                  "evaluation on every other camera. Foreground IoU and pixel accuracy, crop coordinates "
                  "(full-image numbers in reproduce.json):", ""]
        lines += table_lines(results, kinds, methods, spread=True)
        if args.figure:
            lines += ["", f"Fig. acc (IoU and pixel accuracy against labeled views, mean ± sd over seeds): "
                      f"`{args.figure}`.", "", f"![Fig. acc]({Path(args.figure).name})"]
    if families:
        seeds = "; ".join(f"{f} {', '.join(map(str, family_seeds(args, f)))}" for f in families)
        lines += ["", f"Held-out families (docs/regimes.md), seeds: {seeds}:", ""]
        lines += family_lines(results, families, methods)
    lines += ["", "Every unit:", ""] + unit_lines(per_unit, methods)
    lines += ["", "Median seconds per training step (evaluation excluded), averaged over runs, and the share of a "
              "cross step spent in the transfer's forward pass, measured in the loop:", "",
              "| method | s / iteration |", "|---|---|"]
    for m, v in timing["seconds_per_iteration"].items():
        lines.append(f"| {m} | {v:.3f} |")
    lines += ["", f"Transfer forward share of a cross iteration: {timing['transfer_forward_share']:.1%} "
              f"(runs range {timing['transfer_forward_share_min']:.1%} to {timing['transfer_forward_share_max']:.1%}); "
              "per rig, min / mean / max over its cross runs:", "", "| rig | min | mean | max |", "|---|---|---|---|"]
    lines += [f"| {kind} | {lo:.1%} | {mean:.1%} | {hi:.1%} |"
              for kind, (lo, mean, hi) in timing.get("transfer_forward_share_by_rig", {}).items()]
    lines += ["", "Checks the issue asks for, on the means over units (as measured):", "",
              "| check | result | value |", "|---|---|---|"]
    lines += [f"| {name} | {'PASS' if ok else 'FAIL'} | {val} |" for name, ok, val in check_rows]
    return "\n".join(lines) + "\n"


def write_figure(path: Path, results: dict, kinds: list[str], methods: list[str]) -> None:
    """Fig. acc of the paper: per Table 1 rig, IoU (top) and pixel accuracy (bottom) against the
    number of labeled views, one line per method, error bars the sample sd over seeds."""
    import matplotlib

    matplotlib.use("Agg")  # no display, no GUI toolkit
    import matplotlib.pyplot as plt

    counts = kind_counts(results, kinds)
    fig, axes = plt.subplots(2, len(kinds), figsize=(3.6 * len(kinds), 6.0), squeeze=False, sharex="col")
    for col, kind in enumerate(kinds):
        cell = {(r["method"], r["labeled"]): r for r in results[kind]}
        for row, (key, label) in enumerate((("iou", "IoU"), ("pixel_acc", "pixel accuracy"))):
            ax = axes[row][col]
            for m in methods:
                xs = [c for c in counts[kind] if (m, c) in cell]
                if xs:
                    ax.errorbar(xs, [cell[(m, c)][key] for c in xs], yerr=[cell[(m, c)][f"{key}_std"] for c in xs],
                                marker="o", capsize=3, label=METHOD_NAMES[m])
            ax.set_xticks(counts[kind])
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(kind)
            if row == 1:
                ax.set_xlabel("labeled views")
            if col == 0:
                ax.set_ylabel(label)
    axes[0][0].legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    tmp.replace(path)


def int_list(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def family_seeds(args, family: str) -> tuple[int, ...]:
    """``family``'s seeds of this reproduction: ``--family-seeds``, or its held-out seeds."""
    return tuple(args.family_seeds) if args.family_seeds is not None else regime.seeds_of("heldout", family)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/reproduce")
    p.add_argument("--rigs", default="dome,ring,handheld", help="Table 1 rig kinds ('' for none)")
    p.add_argument("--seeds", default="1,2,3", help="Table 1 rigs' seeds (settings were never chosen on these)")
    p.add_argument("--labeled", default="2,5,8", help="labeled counts on the Table 1 dome and ring rigs")
    p.add_argument("--labeled-handheld", default="2,5,7",
                   help="labeled counts on the Table 1 handheld rig (the paper's Social: 7 at most)")
    p.add_argument("--families", default=",".join(regime.HELDOUT["families"]),
                   help="held-out families of docs/regimes.md ('' for none)")
    p.add_argument("--family-seeds", default=None,
                   help="the families' seeds (default: each family's held-out seeds; held-out seeds only, "
                        "regime.py's split)")
    p.add_argument("--labeled-families", default="2,5", help="labeled counts on the synthetic families")
    p.add_argument("--labeled-real", default="2,3", help="labeled counts on dino and temple")
    p.add_argument("--draws", type=int, default=1, help="labeled draws (run seeds) per rig seed")
    p.add_argument("--methods", default="no_aug,prior,cross")
    p.add_argument("--cameras", type=int, default=16)
    p.add_argument("--frames", type=int, default=20)
    p.add_argument("--image-size", default="160x120")
    p.add_argument("--size", type=int, default=96, help="network input size")
    p.add_argument("--preset", default="small")
    p.add_argument("--iterations", type=int, default=600)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="any other spec field, for every run of every rig (repeatable)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--jobs", type=int, default=2, help="worker processes")
    p.add_argument("--threads", type=int, default=1, help="torch threads per worker")
    p.add_argument("--dry-run", action="store_true", help="print the units and their base spec; train nothing")
    p.add_argument("--finished-only", action="store_true",
                   help="train nothing: report the (unit, labeled count) cells whose runs all finished, and "
                        "name the ones left out (a reproduction stopped for time)")
    p.add_argument("--doc", help="write the markdown report here (e.g. docs/reproduction.md)")
    p.add_argument("--figure", help="write Fig. acc here as a PNG (IoU and pixel accuracy against labeled views "
                                    "on the Table 1 rigs), e.g. docs/fig-acc.png")
    args = p.parse_args(argv)
    args.seeds = int_list(args.seeds)
    args.family_seeds = None if args.family_seeds is None else int_list(args.family_seeds)
    args.labeled, args.labeled_families, args.labeled_real = (int_list(args.labeled), int_list(args.labeled_families),
                                                              int_list(args.labeled_real))
    args.labeled_handheld = int_list(args.labeled_handheld)
    args.rigs = [k for k in args.rigs.split(",") if k]
    args.families = [f for f in args.families.split(",") if f]
    args.methods = args.methods.split(",")
    unknown = [k for k in args.rigs if k not in RIG_KINDS] + [f for f in args.families if f not in regime.FAMILIES]
    if unknown:
        p.error(f"--rigs / --families: unknown {unknown}")
    # regime.py's split (docs/regimes.md): a number reported here must never have informed a choice.
    wrong = regime.wrong_side("heldout", args.families, args.family_seeds)
    if wrong:
        p.error(f"--families / --family-seeds: {wrong} are not on the held-out side of docs/regimes.md's split")
    if args.draws < 1:
        p.error("--draws: at least 1")
    spec_settings(args.set)  # refuse a malformed --set before any training
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    units: list[Unit] = ([(kind, seed, d) for kind in args.rigs for seed in args.seeds for d in range(args.draws)]
                         + [(f, seed, d) for f in args.families for seed in family_seeds(args, f) for d in range(args.draws)])
    if args.dry_run:
        example = ExperimentSpec(rig="RIG", labeled_count=1)  # validates --set against the spec
        base = base_spec(Path("RIG"), args, 0).model_dump(exclude={"rig", "seed"})
        changed = {k: v for k, v in base.items() if v != example.model_dump().get(k)}
        print(f"{len(units)} units, base spec (beyond the spec's defaults) for every one: {json.dumps(changed)}")
        for unit in units:
            rig, seed, draw = unit
            counts = unit_counts(unit, args)
            print(f"  {unit_name(unit)}: run seed {seed + DRAW_STRIDE * draw}, labeled {counts}, methods "
                  f"{','.join(args.methods)}")
        return 0
    started = time.time()
    per_unit: dict[Unit, list[dict]] = {}
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(run_unit, unit, args) for unit in units]
        for future in as_completed(futures):
            unit, rows = future.result()
            per_unit[unit] = rows
            if rows:
                print(f"== {unit_name(unit)} ({(time.time() - started) / 60:.1f} min)", flush=True)
                print(format_table(rows, args.methods, sorted({r["labeled"] for r in rows})), flush=True)
    # Cells a --finished-only report lacks: (unit, labeled count) pairs asked for but not finished.
    missing = [f"{unit_name(u)} at {k}" for u in units for k in unit_counts(u, args)
               if k not in {r["labeled"] for r in per_unit[u]}]
    if missing:
        print(f"not finished, left out of this report: {', '.join(missing)}")
    per_unit = {unit: per_unit[unit] for unit in units if per_unit[unit]}  # stable order
    if not per_unit:
        print("no unit has a finished run: nothing to report")
        return 1
    rigs = list(dict.fromkeys(rig for rig, _, _ in per_unit))
    results = {rig: mean_rows({u: rows for u, rows in per_unit.items() if u[0] == rig}) for rig in rigs}

    every = [r for rows in per_unit.values() for r in rows]
    timing = {"seconds_per_iteration": {}}
    for m in args.methods:
        vals = [r["seconds_per_iteration"] for r in every if r["method"] == m]
        timing["seconds_per_iteration"][m] = sum(vals) / max(1, len(vals))
    shares = [r["transfer_forward_share"] for r in every if r["method"] == "cross"] or [0.0]
    timing.update(transfer_forward_share=sum(shares) / len(shares), transfer_forward_share_min=min(shares),
                  transfer_forward_share_max=max(shares), transfer_forward_share_by_rig={})
    for rig in rigs:
        rig_shares = [r["transfer_forward_share"] for u, rows in per_unit.items() if u[0] == rig for r in rows
                      if r["method"] == "cross"]
        if rig_shares:
            timing["transfer_forward_share_by_rig"][rig] = [min(rig_shares), sum(rig_shares) / len(rig_shares),
                                                            max(rig_shares)]
    check_rows = checks(results)
    if "cross" in args.methods:
        check_rows.append(("transfer forward share of a cross iteration < 15% (every run)",
                           timing["transfer_forward_share_max"] < 0.15,
                           f"mean {timing['transfer_forward_share']:.1%}, max {timing['transfer_forward_share_max']:.1%}"))
    wall = time.time() - started
    for name, ok, val in check_rows:
        print(f"{'PASS' if ok else 'FAIL'}  {name}  ({val})")
    print(json.dumps(timing, indent=1))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "reproduce.json").write_text(json.dumps({
        "args": vars(args), "results": results, "per_unit": {unit_name(u): rows for u, rows in per_unit.items()},
        "timing": timing, "checks": check_rows, "wall_seconds": wall, "not_finished": missing}, indent=1))
    kinds = [k for k in results if k in RIG_KINDS]
    if args.figure and kinds:
        write_figure(Path(args.figure), results, kinds, args.methods)
        print(f"wrote {args.figure}")
    if args.doc:
        command = shlex.join(["python", "benchmarks/reproduction/reproduce.py",
                              *(argv if argv is not None else sys.argv[1:])])
        Path(args.doc).write_text(markdown(results, per_unit, args, timing, check_rows, command, wall, missing))
        print(f"wrote {args.doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
