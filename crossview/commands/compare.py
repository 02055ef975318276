"""Train the methods x labeled-views grid and print the paper's Table 1.

``crossview compare --rig DIR --methods no_aug,prior,cross --labeled 2,5,8 --out DIR``

Each run gets its own folder ``OUT/<method>-L<k>/`` (spec, metrics, run.rrd, checkpoint). The
labeled cameras for k views are the first k of one seeded shuffle of the label pool, so the sets
are nested (2 of 5 of 8) and every method at k sees the same labels. The pool defaults to half
of the cameras (every other one), as the paper annotated half of its sampled cameras.
``--cameras N`` (N cameras spread evenly over the rig's order) or ``--cameras a,b,c`` limits
the runs to those cameras: they train on ``OUT/rig/``, a rig folder of only those cameras whose
images and masks link to the original's. Finished runs (result.json present) are kept, so an interrupted comparison picks up where it
stopped. Writes OUT/results.csv, OUT/results.json and OUT/results.png (IoU and pixel accuracy
against labeled views per method, like the paper's Fig. acc).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from crossview.commands.compare_server import add_server_options
from crossview.commands.remote import print_json
from crossview.commands.train import add_overrides, add_spec_flag, overrides


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rig", required=True, help="rig folder")
    parser.add_argument("--methods", default="no_aug,prior,cross", help="comma list of no_aug, prior, cross")
    parser.add_argument("--labeled", default="2,5,8", help="comma list of labeled-view counts")
    parser.add_argument("--label-pool", default="half", help="half (default), all, or a comma list of cameras")
    parser.add_argument("--spec", help="base spec for every run (.json/.yaml); rig, method and labels are set "
                        "per run, so the base need not give them")
    parser.add_argument("--cameras", help="use only these cameras: a count N (spread evenly in rig order) or a "
                        "comma list of names; the runs train on OUT/rig, a rig folder of those cameras")
    add_spec_flag(parser, "--tolerance", "tolerance_px", "spec field tolerance_px (calibration slack of the transfer "
                  "and the prior)", type=float, metavar="PX")
    parser.add_argument("--out", help="folder for the runs and the results (required without --server)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch and numba threads of the training (default: OMP_NUM_THREADS if set, "
                             "else every core this process may use)")
    add_overrides(parser)
    add_server_options(parser)


def run(args: argparse.Namespace) -> int:
    if args.server:
        from crossview.commands.compare_server import run_on_server

        if args.cameras:
            # A local rig folder of a subset of cameras; a server's rig is its manifest.
            print("crossview compare: error: --cameras makes a local rig folder; not with --server",
                  file=sys.stderr)
            return 2
        return run_on_server(args)
    if not args.out:
        print("crossview compare: error: --out is required (unless the grid goes to a --server)", file=sys.stderr)
        return 2
    from crossview.threads import threads_applied, threads_for_run

    try:
        threads = threads_for_run(args.threads)
    except ValueError as exc:
        print(f"crossview compare: error: {exc}", file=sys.stderr)
        return 2
    # Each run's intra-op threads (torch and the compiled search), for this grid only (issue 24).
    with threads_applied(threads):
        return _run_local(args)


def _run_local(args: argparse.Namespace) -> int:
    from crossview.compare import METHODS, format_table, read_base_fields, run_grid, select_cameras, subset_rig
    from crossview.formats.rig_folder import RigFolder
    from crossview.train.spec import ExperimentSpec, SpecError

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
        # The base is read as fields, not as a spec: compare sets rig and the labels itself.
        fields = read_base_fields(args.spec) if args.spec else {}
        fields.update({"rig": args.rig, **overrides(args)})
        if args.tolerance is not None:
            fields["tolerance_px"] = args.tolerance
        fields.update({"labeled_cameras": None, "labeled_count": 1})
        base = ExperimentSpec(**fields)
        if not Path(args.rig, "rig.json").exists():
            raise SpecError(f"--rig: {args.rig} has no rig.json", ["rig"])
        cameras = select_cameras(RigFolder.open(args.rig).rig.names, args.cameras) if args.cameras else None
    except SpecError as exc:
        print(f"crossview compare: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    if cameras is not None:
        rig_dir = subset_rig(Path(args.rig), cameras, out / "rig")
        print(f"compare: {len(cameras)} cameras ({', '.join(cameras)}) in {rig_dir}", file=sys.stderr)
        base = base.model_copy(update={"rig": str(rig_dir)})
    rows = run_grid(base, methods, counts, out, pool=args.label_pool, progress=not args.quiet,
                    log=lambda s: print(s, file=sys.stderr))
    wrote = f"wrote {out / 'results.csv'}, {out / 'results.json'}, {out / 'results.png'}"
    if args.json:  # the document run_grid wrote, and nothing else on stdout
        import json

        print(wrote, file=sys.stderr)
        print_json({"comparison": None, "results": json.loads((out / "results.json").read_text())})
        return 0
    print(format_table(rows, methods, counts))
    print(f"\n{wrote}")
    return 0
