"""List a server's runs: ``crossview runs --server URL [--comparison ID] [--state STATE] [--json]``.

One line per run, in id order: id, comparison, method, labeled views, state, attempt, the last
iteration and loss, the evaluation IoU (the final IoU once it succeeded) and its worker. With
``--json``, ``{"runs": [...]}``: every run as GET /api/runs lists it, all pages.
"""
from __future__ import annotations

import argparse

from crossview.client.models import RUN_STATES
from crossview.commands.remote import add_json_flag, add_server_arguments, client, print_json
from crossview.errors import UsageError

HEADER = ("run", "comparison", "method", "L", "state", "attempt", "iteration", "loss", "iou", "worker")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_server_arguments(parser)
    parser.add_argument("--comparison", type=int, help="only this comparison's runs")
    parser.add_argument("--state", choices=RUN_STATES, help="only runs in this state")
    add_json_flag(parser, '{"runs": [...]}')


def _cell(value) -> str:
    if value is None:
        return "-"
    return f"{value:.4f}" if isinstance(value, float) else str(value)


def format_runs(runs) -> str:
    rows = [HEADER] + [tuple(_cell(v) for v in (r.id, r.comparison_id, r.method, r.labeled, r.state, r.attempt,
                                                r.iteration, r.loss, r.iou if r.iou is not None else r.eval_iou,
                                                r.worker)) for r in runs]
    widths = [max(len(row[i]) for row in rows) for i in range(len(HEADER))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in rows)


def run(args: argparse.Namespace) -> int:
    if args.comparison is not None and args.comparison < 1:
        raise UsageError(f"--comparison: expected a comparison id >= 1, got {args.comparison}")
    with client(args) as cv:
        runs = cv.runs(comparison=args.comparison, state=args.state)
    if args.json:
        print_json({"runs": [r.raw for r in runs]})
    else:
        print(format_runs(runs))
    return 0
