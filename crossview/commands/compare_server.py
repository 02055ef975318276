"""``crossview compare --server URL --rig RIG ...``: the grid that ``crossview compare`` trains
locally, submitted to a server as one comparison (its runs train on the server's workers).

Prints the comparison's id; with ``--wait`` follows it to the end (progress on stderr) and
prints Table 1 as the local command does; ``--out DIR`` then also keeps results.json and
results.png there. The labels are drawn on the server exactly as locally (same pool, same seed).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from crossview.commands.remote import add_json_flag, add_server_arguments, client, print_json
from crossview.errors import UsageError

GRID_FIELDS = ("name", "rig", "method", "labeled_cameras", "labeled_count", "label_pool")


def add_server_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("on a server (--server): --rig is the server's rig id or name")
    add_server_arguments(group, required=False)
    group.add_argument("--wait", action="store_true", help="follow the comparison to the end and print Table 1")
    group.add_argument("--poll", type=float, default=2.0, help="seconds between looks while waiting (default 2)")
    group.add_argument("--name", default="", help="the comparison's name on the server")
    add_json_flag(group, "{comparison, results}: the comparison as submitted (or, with --wait, finished) and "
                  "Table 1 (null without --wait)")


def _overrides(args: argparse.Namespace) -> dict:
    try:  # crossview/commands/train.py once the command modules moved there; crossview/train/cli.py before
        from crossview.commands.train import overrides
    except ImportError:
        from crossview.train.cli import overrides
    return overrides(args)


def comparison_body(args: argparse.Namespace) -> dict:
    """The POST /api/comparisons body for the command line's grid."""
    from crossview.compare import METHODS
    from crossview.train.spec import load_spec

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise UsageError(f"--methods: unknown {bad or 'empty list'} (choose from {', '.join(METHODS)})")
    try:
        counts = sorted({int(k) for k in args.labeled.split(",") if k.strip()})
    except ValueError:
        raise UsageError(f"--labeled: expected a comma list of integers, got {args.labeled!r}") from None
    base = load_spec(args.spec).model_dump(mode="json") if args.spec else {}
    base = {k: v for k, v in {**base, **_overrides(args)}.items() if k not in GRID_FIELDS}
    if getattr(args, "tolerance", None) is not None:
        base["tolerance_px"] = args.tolerance
    pool = args.label_pool if args.label_pool in ("half", "all") else \
        [c.strip() for c in args.label_pool.split(",") if c.strip()]
    return {"rig": args.rig, "name": args.name, "base_spec": base, "methods": methods, "labeled": counts,
            "label_pool": pool}


def run_on_server(args: argparse.Namespace) -> int:
    body = comparison_body(args)
    with client(args) as cv:
        comparison = cv.compare(body["rig"], name=body["name"], base_spec=body["base_spec"], methods=body["methods"],
                                labeled=body["labeled"], label_pool=body["label_pool"])
        cid = comparison.id
        print(f"comparison {cid}: {len(comparison.runs)} runs queued on rig {comparison.rig_id} "
              f"(manifest {comparison.manifest_version} {comparison.manifest_hash[:12]})", file=sys.stderr)
        if not args.wait:
            if args.json:
                print_json({"comparison": comparison.raw, "results": None})
            else:
                print(cid)
            return 0
        if not args.json:
            print(cid, flush=True)  # at once: a script may follow it elsewhere while this waits

        def show(current) -> None:
            states = ", ".join(f"{n} {s}" for s, n in sorted(current.states.items()))
            print(f"comparison {cid}: {states}", file=sys.stderr)

        comparison = cv.wait(cid, poll=args.poll, on_change=show)
        results = cv.results(cid)
        if args.out:
            out = Path(args.out)
            out.mkdir(parents=True, exist_ok=True)
            (out / "results.json").write_text(json.dumps(results.raw, indent=2) + "\n")
            (out / "results.png").write_bytes(cv.results_png(cid))
    failed = [c for c in results.cells if c.state != "succeeded"]
    if args.json:
        print_json({"comparison": comparison.raw, "results": results.raw})
    else:
        print(results.table)
    for cell in failed:
        print(f"run {cell.run} ({cell.method} L{cell.labeled}) {cell.state}", file=sys.stderr)
    return 1 if failed else 0
