"""Train the methods x labeled-views grid and print the paper's Table 1.

``crossview compare --rig DIR --methods no_aug,prior,cross --labeled 2,5,8 --out DIR``

Each run gets its own folder ``OUT/<method>-L<k>/`` (spec, metrics, run.rrd, checkpoint). The
labeled cameras for k views are the first k of one seeded shuffle of the label pool, so the sets
are nested (2 of 5 of 8) and every method at k sees the same labels. The pool defaults to half
of the cameras (every other one), as the paper annotated half of its sampled cameras.
Finished runs (result.json present) are kept, so an interrupted comparison picks up where it
stopped. Writes OUT/results.csv, OUT/results.json and OUT/results.png (IoU and pixel accuracy
against labeled views per method, like the paper's Fig. acc).
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

from crossview.formats.rig_folder import RigFolder, write_json_atomic
from crossview.train.cli import add_overrides, overrides
from crossview.train.spec import ExperimentSpec, SpecError, load_spec, resolve_labeled_cameras

METHODS = ("no_aug", "prior", "cross")
METHOD_NAMES = {"no_aug": "No aug", "prior": "Prior", "cross": "Cross"}


def label_pool(names: list[str], pool: str) -> list[str]:
    if pool == "half":
        return names[::2]
    if pool == "all":
        return list(names)
    chosen = [p.strip() for p in pool.split(",") if p.strip()]
    unknown = [c for c in chosen if c not in names]
    if unknown:
        raise SpecError(f"--label-pool: cameras {unknown} are not in the rig", ["label_pool"])
    return chosen


def grid_specs(base: ExperimentSpec, rig_names: list[str], methods, counts, pool: list[str]) -> list[ExperimentSpec]:
    specs = []
    for k in counts:
        if k > len(pool):
            raise SpecError(f"--labeled: {k} labeled views requested but the label pool has {len(pool)} cameras",
                            ["labeled_count"])
        draw = base.model_copy(update={"labeled_cameras": None, "labeled_count": k, "label_pool": pool})
        labeled = resolve_labeled_cameras(ExperimentSpec(**draw.model_dump()), rig_names)
        for method in methods:
            specs.append(ExperimentSpec(**{**base.model_dump(), "method": method, "labeled_cameras": labeled,
                                           "labeled_count": None, "label_pool": pool,
                                           "name": f"{method}-L{k}"}))
    return specs


def format_table(rows: list[dict], methods, counts) -> str:
    """The paper's Table 1 layout: methods down, (IoU | pixel acc.) x labeled views across."""
    cell = {(r["method"], r["labeled"]): r for r in rows}
    head = ["Model"] + [f"IoU@{k}" for k in counts] + [f"Acc@{k}" for k in counts]
    lines = [" | ".join(f"{h:>8}" for h in head)]
    lines.append("-" * len(lines[0]))
    for m in methods:
        vals = []
        for key in ("iou", "pixel_acc"):
            for k in counts:
                r = cell.get((m, k))
                vals.append(f"{r[key]:.3f}" if r and r.get(key) is not None else "-")
        lines.append(" | ".join(f"{v:>8}" for v in [METHOD_NAMES.get(m, m)] + vals))
    return "\n".join(lines)


def plot(rows: list[dict], methods, counts, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"no_aug": "tab:blue", "prior": "tab:green", "cross": "tab:red"}
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, key, label in zip(axes, ("iou", "pixel_acc"), ("mean IoU", "pixel accuracy")):
        for m in methods:
            pts = sorted((r["labeled"], r[key]) for r in rows if r["method"] == m and r.get(key) is not None)
            if pts:
                ax.plot(*zip(*pts), marker="o", label=METHOD_NAMES.get(m, m), color=colors.get(m))
        ax.set_xlabel("labeled views")
        ax.set_ylabel(label)
        ax.set_xticks(list(counts))
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_grid(base: ExperimentSpec, methods, counts, out: Path, *, pool: str = "half", progress: bool = True,
             log=print) -> list[dict]:
    from crossview.train.offline import run_offline

    names = RigFolder.open(base.rig).rig.names
    specs = grid_specs(base, names, methods, counts, label_pool(names, pool))
    rows = []
    for i, spec in enumerate(specs, 1):
        run_dir = out / spec.name
        result_path = run_dir / "result.json"
        if _finished_with(run_dir, spec):
            log(f"[{i}/{len(specs)}] {spec.name}: kept finished run in {run_dir}")
        else:
            if result_path.exists():
                log(f"[{i}/{len(specs)}] {spec.name}: the finished run in {run_dir} had another spec or was "
                    "cancelled; training it again")
            log(f"[{i}/{len(specs)}] {spec.name}: labeled {', '.join(spec.labeled_cameras)}")
            run_offline(spec, run_dir, progress=progress)
        summary = json.loads(result_path.read_text())
        rows.append({"method": spec.method, "labeled": len(spec.labeled_cameras),
                     "labeled_cameras": spec.labeled_cameras, **summary["metrics"],
                     "seconds_per_iteration": summary["seconds_per_iteration"],
                     "transfer_forward_share": summary["transfer_forward_share"], "run": spec.name})
    write_outputs(rows, methods, counts, out, title=Path(base.rig).name)
    return rows


def _finished_with(run_dir: Path, spec: ExperimentSpec) -> bool:
    """A finished, uncancelled run of exactly this spec is in ``run_dir`` (a run of another spec,
    say an earlier lambda_s, must not be reported under this one)."""
    result_path, spec_path = run_dir / "result.json", run_dir / "spec.json"
    if not (result_path.exists() and spec_path.exists()):
        return False
    if json.loads(result_path.read_text()).get("cancelled"):
        return False
    try:
        saved = load_spec(spec_path)  # fields added since it was saved take their defaults
    except (SpecError, ValueError):
        return False
    return saved.model_dump() == spec.model_dump()


def write_outputs(rows, methods, counts, out: Path, title: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "results.json", {"methods": list(methods), "labeled": list(counts), "runs": rows})
    keys = ["method", "labeled", "iou", "pixel_acc", "iou_full", "pixel_acc_full", "views",
            "seconds_per_iteration", "transfer_forward_share", "run"]
    with open(out / "results.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    plot(rows, methods, counts, out / "results.png", title)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rig", required=True, help="rig folder")
    parser.add_argument("--methods", default="no_aug,prior,cross", help="comma list of no_aug, prior, cross")
    parser.add_argument("--labeled", default="2,5,8", help="comma list of labeled-view counts")
    parser.add_argument("--label-pool", default="half", help="half (default), all, or a comma list of cameras")
    parser.add_argument("--spec", help="base spec for every run (.json/.yaml); method and labels are set per run")
    parser.add_argument("--out", help="folder for the runs and the results (required without --server)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    add_overrides(parser)
    from crossview.commands.compare_server import add_server_options

    add_server_options(parser)


def run(args: argparse.Namespace) -> int:
    if args.server:
        from crossview.commands.compare_server import run_on_server

        return run_on_server(args)
    if not args.out:
        print("crossview compare: error: --out is required (unless the grid goes to a --server)", file=sys.stderr)
        return 2
    try:
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
        bad = [m for m in methods if m not in METHODS]
        if bad or not methods:
            raise SpecError(f"--methods: unknown {bad or 'empty list'} (choose from {', '.join(METHODS)})", ["method"])
        try:
            counts = sorted({int(k) for k in args.labeled.split(",") if k.strip()})
        except ValueError:
            raise SpecError(f"--labeled: expected a comma list of integers, got {args.labeled!r}", ["labeled_count"]) from None
        if not counts or min(counts) < 1:
            raise SpecError("--labeled: counts must be positive integers", ["labeled_count"])
        base = load_spec(args.spec) if args.spec else None
        fields = {**(base.model_dump() if base else {}), "rig": args.rig, **overrides(args)}
        fields.update({"labeled_cameras": None, "labeled_count": 1})
        base = ExperimentSpec(**fields)
        if not Path(args.rig, "rig.json").exists():
            raise SpecError(f"--rig: {args.rig} has no rig.json", ["rig"])
    except SpecError as exc:
        print(f"crossview compare: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    rows = run_grid(base, methods, counts, out, pool=args.label_pool, progress=not args.quiet,
                    log=lambda s: print(s, file=sys.stderr))
    print(format_table(rows, methods, counts))
    print(f"\nwrote {out / 'results.csv'}, {out / 'results.json'}, {out / 'results.png'}")
    return 0
