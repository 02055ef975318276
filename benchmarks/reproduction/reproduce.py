"""Reproduce the paper's Table 1 protocol on synthetic rigs and on the Middlebury dino.

    .venv/bin/python benchmarks/reproduction/reproduce.py --out runs/reproduce

Synthetic part: for each rig kind (dome, ring, handheld with calibration noise) and each seed
of ``--seeds``, a `crossview synth` rig of 16 cameras x 20 frames written with that seed;
labeled views 2 / 5 / 8 drawn (nested, by the same seed) from half of the cameras, as the
paper annotated half; methods no_aug / prior / cross; evaluation on every camera that is not
labeled (synthetic rigs have ground truth everywhere). One seed is one scene and one labeled
draw; the table reports the mean and spread over seeds, and every seed's numbers.
Middlebury part: the dino ring (one frame, masks by the authors' recipe), 3 labeled views drawn
(per seed) from the good-silhouette views, evaluation on the other good views.

The (seed, rig) grids run in ``--jobs`` worker processes of ``--threads`` torch threads each.
Prints the Table 1 layout, seconds per iteration of each method, the share of a cross
iteration spent in shape transfer, and the checks the issue asks for (PASS / FAIL as measured);
writes runs/.../reproduce.json and, with --doc, docs/reproduction.md. Finished runs are kept, so
an interrupted reproduction resumes where it stopped.
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from crossview.compare import METHOD_NAMES, format_table, run_grid  # noqa: E402
from crossview.train.spec import ExperimentSpec  # noqa: E402

RIG_KINDS = {"dome": {}, "ring": {}, "handheld": {"calib_noise": 1.0}}
MIDDLEBURY = REPO.parent / "shared" / "data" / "middlebury" / "dinoSparseRing"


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


def make_dino(out: Path, size: tuple[int, int]) -> tuple[Path, list[str]]:
    from crossview.datasets.middlebury import load_ring, write_rig_folder

    folder = out / "rigs" / "dino"
    ring = load_ring(MIDDLEBURY).resized(size)
    if not (folder / "rig.json").exists():
        # Masks only for the good views: the others are unlabeled images, never evaluated.
        write_rig_folder(ring, folder, cameras=list(ring.good))
    return folder, list(ring.good)


def tolerance_for(kind: str, text: str) -> float:
    """``--tolerance-px``: one number for every rig, or ``KIND=PX,...`` (rigs not named: 0)."""
    if "=" not in text:
        return float(text)
    for part in text.split(","):
        name, _, value = part.partition("=")
        if name.strip() == kind:
            return float(value)
    return 0.0


def base_spec(rig: Path, args, seed: int, kind: str) -> ExperimentSpec:
    fields = dict(rig=str(rig), labeled_count=1, preset=args.preset, input_size=args.size,
                  iterations=args.iterations, lr=args.lr, lambda_s=args.lambda_s, lambda_p=args.lambda_p,
                  eval_interval=args.iterations, log_interval=max(1, args.iterations // 5),
                  checkpoint_interval=args.iterations, seed=seed, device=args.device,
                  transfer_method=args.transfer_method, tolerance_px=tolerance_for(kind, args.tolerance_px))
    # --set has the last word, and --set-for over it for its rig kind.
    return ExperimentSpec(**{**fields, **spec_settings(args.set), **spec_settings(settings_for(kind, args.set_for))})


def per_kind_settings(pairs: list[str]) -> list[tuple[str, str]]:
    """``--set-for KIND:FIELD=VALUE`` (repeatable) as (KIND, "FIELD=VALUE") pairs."""
    out = []
    for pair in pairs:
        kind, sep, setting = pair.partition(":")
        if not sep or not kind or "=" not in setting:
            raise SystemExit(f"--set-for: expected KIND:FIELD=VALUE, got {pair!r}")
        out.append((kind, setting))
    return out


def settings_for(kind: str, pairs: list[str]) -> list[str]:
    """The FIELD=VALUE pairs that ``--set-for`` gives one rig kind."""
    return [setting for name, setting in per_kind_settings(pairs) if name == kind]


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


def run_unit(kind: str, seed: int, args) -> tuple[str, int, list[dict]]:
    """One rig's grid (or the dino's) for one seed, in a worker process."""
    import torch

    torch.set_num_threads(args.threads)
    out = Path(args.out) / f"seed{seed}"
    methods = args.methods.split(",")
    log = lambda s: print(f"  [seed {seed} {kind}] {s}", flush=True)  # noqa: E731
    if kind == "dino":
        rig, good = make_dino(out, (160, 120))
        rows = run_grid(base_spec(rig, args, seed, kind), methods, [3], out / "dino", pool=",".join(good), progress=False,
                        log=log)
    else:
        rig = make_rig(kind, out, args, seed)
        rows = run_grid(base_spec(rig, args, seed, kind), methods, [int(k) for k in args.labeled.split(",")], out / kind,
                        pool="half", progress=False, log=log)
    return kind, seed, rows


def mean_rows(per_seed: dict[int, list[dict]]) -> list[dict]:
    """Rows of the mean over seeds per (method, labeled), with the spread (sample std) and values."""
    cells: dict[tuple, list[dict]] = {}
    for rows in per_seed.values():
        for r in rows:
            cells.setdefault((r["method"], r["labeled"]), []).append(r)
    out = []
    for (method, labeled), rs in cells.items():
        row = {"method": method, "labeled": labeled, "seeds": len(rs)}
        for key in ("iou", "pixel_acc", "iou_full", "pixel_acc_full"):
            vals = [r[key] for r in rs]
            row[key] = statistics.fmean(vals)
            row[f"{key}_std"] = statistics.stdev(vals) if len(vals) > 1 else 0.0
            row[f"{key}_values"] = vals
        out.append(row)
    return out


def checks(results: dict) -> list[tuple[str, bool, str]]:
    out = []
    for kind, rows in results.items():
        if kind == "dino":
            continue
        cell = {(r["method"], r["labeled"]): r for r in rows}
        counts = sorted({r["labeled"] for r in rows})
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
    return out


def table_lines(results: dict, kinds: list[str], counts: list[int], methods: list[str], spread: bool) -> list[str]:
    head = "| Model | " + " | ".join(f"{k} IoU@{c}" for k in kinds for c in counts) + " | " + \
        " | ".join(f"{k} Acc@{c}" for k in kinds for c in counts) + " |"
    lines = [head, "|" + "---|" * (1 + 2 * len(kinds) * len(counts))]
    for m in methods:
        vals = []
        for key in ("iou", "pixel_acc"):
            for k in kinds:
                cell = {(r["method"], r["labeled"]): r for r in results[k]}
                for c in counts:
                    r = cell.get((m, c))
                    if r is None:
                        vals.append("-")
                    elif spread and r.get("seeds", 1) > 1:
                        vals.append(f"{r[key]:.3f} ± {r[key + '_std']:.3f}")
                    else:
                        vals.append(f"{r[key]:.3f}")
        lines.append(f"| {METHOD_NAMES[m]} | " + " | ".join(vals) + " |")
    return lines


def seed_gains(per_seed: dict, kind: str, count: int) -> str:
    """cross - no_aug IoU at ``count`` labeled views, per seed."""
    parts = []
    for seed, results in sorted(per_seed.items()):
        cell = {(r["method"], r["labeled"]): r for r in results.get(kind, [])}
        if ("cross", count) in cell and ("no_aug", count) in cell:
            parts.append(f"seed {seed}: {cell[('cross', count)]['iou'] - cell[('no_aug', count)]['iou']:+.3f}")
    return ", ".join(parts)


def markdown(results: dict, per_seed: dict, args, timing: dict, check_rows, command: str, wall: float) -> str:
    kinds = [k for k in results if k != "dino"]
    counts = sorted({r["labeled"] for k in kinds for r in results[k]})
    methods = [m for m in ("no_aug", "prior", "cross") if any(r["method"] == m for k in results for r in results[k])]
    seeds = sorted(per_seed)
    lines = ["# Reproduction of Table 1", "",
             "Measured by:", "", f"    {command}", "",
             f"Machine: {cpu_name()}, CPU only; {args.jobs} worker processes of {args.threads} torch thread(s) each. "
             f"Wall time {wall / 60:.1f} min.",
             f"Settings: preset `{args.preset}`, input {args.size} px, {args.iterations} iterations per run, lr {args.lr}, "
             f"lambda_s {args.lambda_s}, lambda_p {args.lambda_p}, transfer `{args.transfer_method}`, "
             f"tolerance_px {args.tolerance_px}, "
             + "".join(f"{name} {value}, " for name, value in spec_settings(args.set).items())
             + "".join(f"on {kind} {setting.replace('=', ' ')}, " for kind, setting in per_kind_settings(args.set_for)) +
             f"rigs of {args.cameras} cameras x {args.frames} frames at {args.image_size}; seeds {', '.join(map(str, seeds))} "
             "(one seed: one scene of each kind and one labeled draw); "
             "labeled views drawn (nested) from half of the cameras; evaluation on every other camera.", "",
             f"Mean foreground IoU and pixel accuracy on the evaluation views, crop coordinates, mean ± sample standard "
             f"deviation over the {len(seeds)} seeds (full-image numbers are in reproduce.json):", ""]
    lines += table_lines(results, kinds, counts, methods, spread=True)
    for seed in seeds:
        lines += ["", f"Seed {seed}:", ""]
        lines += table_lines(per_seed[seed], [k for k in per_seed[seed] if k != "dino"], counts, methods, spread=False)
    if "dino" in results:
        lines += ["", "Middlebury dino (one frame, 3 labeled good views drawn per seed, evaluation on the other good "
                  "views), mean ± std over seeds, then per seed:", "",
                  "| Model | IoU | pixel acc. |", "|---|---|---|"]
        for r in results["dino"]:
            lines.append(f"| {METHOD_NAMES[r['method']]} | {r['iou']:.3f} ± {r['iou_std']:.3f} | "
                         f"{r['pixel_acc']:.3f} ± {r['pixel_acc_std']:.3f} |")
        lines += ["", "| seed | Model | IoU | pixel acc. | labeled |", "|---|---|---|---|---|"]
        for seed in seeds:
            for r in per_seed[seed].get("dino", []):
                lines.append(f"| {seed} | {METHOD_NAMES[r['method']]} | {r['iou']:.3f} | {r['pixel_acc']:.3f} | "
                             f"{', '.join(r['labeled_cameras'])} |")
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
    lines += ["",
              "Checks the issue asks for, on the means over seeds (as measured):", "",
              "| check | result | value |", "|---|---|---|"]
    lines += [f"| {name} | {'PASS' if ok else 'FAIL'} | {val} |" for name, ok, val in check_rows]
    lines += ["", "cross - no_aug IoU at the smallest labeled count, per seed: "]
    lines += [f"- {kind}: {seed_gains(per_seed, kind, counts[0])}" for kind in kinds]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/reproduce")
    p.add_argument("--rigs", default="dome,ring,handheld")
    p.add_argument("--methods", default="no_aug,prior,cross")
    p.add_argument("--labeled", default="2,5,8")
    p.add_argument("--cameras", type=int, default=16)
    p.add_argument("--frames", type=int, default=20)
    p.add_argument("--image-size", default="160x120")
    p.add_argument("--size", type=int, default=64, help="network input size")
    p.add_argument("--preset", default="tiny")
    p.add_argument("--iterations", type=int, default=300)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--lambda-s", type=float, default=0.3)
    p.add_argument("--lambda-p", type=float, default=0.1)
    p.add_argument("--transfer-method", default="direct")
    p.add_argument("--tolerance-px", default="0",
                   help="tolerance_px of every run, or per rig kind as KIND=PX,... (e.g. handheld=3; others 0)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="any other spec field for every run, e.g. --set cross_supervision=paper (repeatable; "
                        "the L_S fields of before cross_supervision, e.g. source_push=labeled, are read as before)")
    p.add_argument("--set-for", action="append", default=[], metavar="KIND:FIELD=VALUE",
                   help="a spec field for one rig kind's runs, over --set, e.g. --set-for dome:lambda_s=0.6 (repeatable)")
    p.add_argument("--seeds", default="1,2,3",
                   help="rig and draw seeds (settings were chosen on seed-0 rigs, never on these)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--jobs", type=int, default=2, help="worker processes")
    p.add_argument("--threads", type=int, default=1, help="torch threads per worker")
    p.add_argument("--middlebury", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--doc", help="write the markdown report here (e.g. docs/reproduction.md)")
    args = p.parse_args(argv)

    seeds = [int(v) for v in args.seeds.split(",")]
    kinds = args.rigs.split(",") + (["dino"] if args.middlebury and MIDDLEBURY.exists() else [])
    # Checked before hours of training: each pair's form, and that its rig kind is run.
    for kind, setting in per_kind_settings(args.set_for):
        if kind not in kinds:
            raise SystemExit(f"--set-for: {kind!r} is not one of the rigs run ({', '.join(kinds)}), "
                             f"in {kind}:{setting}")
    started = time.time()
    per_seed: dict[int, dict[str, list[dict]]] = {seed: {} for seed in seeds}
    # Synthetic grids first (the long ones), the dino's last.
    units = [(kind, seed) for kind in kinds for seed in seeds]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(run_unit, kind, seed, args) for kind, seed in units]
        for future in as_completed(futures):
            kind, seed, rows = future.result()
            per_seed[seed][kind] = rows
            print(f"== seed {seed} {kind} ({(time.time() - started) / 60:.1f} min)", flush=True)
            print(format_table(rows, args.methods.split(","), sorted({r["labeled"] for r in rows})), flush=True)
    per_seed = {seed: {kind: per_seed[seed][kind] for kind in kinds} for seed in seeds}  # stable order
    results = {kind: mean_rows({seed: per_seed[seed][kind] for seed in seeds}) for kind in kinds}

    every = [r for seed in seeds for rows in per_seed[seed].values() for r in rows]
    timing = {"seconds_per_iteration": {}}
    for m in args.methods.split(","):
        vals = [r["seconds_per_iteration"] for r in every if r["method"] == m]
        timing["seconds_per_iteration"][m] = sum(vals) / max(1, len(vals))
    shares = [r["transfer_forward_share"] for r in every if r["method"] == "cross"] or [0.0]
    timing.update(transfer_forward_share=sum(shares) / len(shares), transfer_forward_share_min=min(shares),
                  transfer_forward_share_max=max(shares), transfer_forward_share_by_rig={})
    for kind in kinds:
        rig_shares = [r["transfer_forward_share"] for seed in seeds for r in per_seed[seed][kind]
                      if r["method"] == "cross"]
        if rig_shares:
            timing["transfer_forward_share_by_rig"][kind] = [min(rig_shares), sum(rig_shares) / len(rig_shares),
                                                             max(rig_shares)]
    check_rows = checks(results)
    if "cross" in args.methods.split(","):
        check_rows.append(("transfer forward share of a cross iteration < 15% (every run)",
                           timing["transfer_forward_share_max"] < 0.15,
                           f"mean {timing['transfer_forward_share']:.1%}, max {timing['transfer_forward_share_max']:.1%}"))
    wall = time.time() - started
    for name, ok, val in check_rows:
        print(f"{'PASS' if ok else 'FAIL'}  {name}  ({val})")
    print(json.dumps(timing, indent=1))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "reproduce.json").write_text(json.dumps({"args": vars(args), "results": results, "per_seed": per_seed,
                                                    "timing": timing, "checks": check_rows, "wall_seconds": wall},
                                                   indent=1))
    if args.doc:
        command = "python benchmarks/reproduction/reproduce.py " + " ".join(argv if argv is not None else sys.argv[1:])
        Path(args.doc).write_text(markdown(results, per_seed, args, timing, check_rows, command, wall))
        print(f"wrote {args.doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
