"""Which views to label next: ``crossview suggest RUN --count K``.

RUN is a run folder (``crossview train`` / ``compare`` / ``pull``: its checkpoint.pt, and the rig
folder its spec names or ``--rig``), ranked here on the CPU; or, with ``--server``, a run id, whose
suggestions the worker ranked when the run succeeded (GET /api/runs/{id}/suggestions). One line
per view, best first: frame, camera, score and the reason (docs/suggest.md has the rule). With
``--json``, ``{"suggestions": [...]}``.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from crossview.commands.remote import add_json_flag, add_server_arguments, client, print_json
from crossview.errors import UsageError

MAX_COUNT = 100  # crossview.suggest.MAX_COUNT (not imported: building the parser stays light)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", help="a run folder, or a run id with --server")
    parser.add_argument("--count", type=int, default=10, help=f"how many views, 1 to {MAX_COUNT} (default 10)")
    parser.add_argument("--rig", default=None, help="offline: the rig folder (default: the one the run's spec names)")
    parser.add_argument("--device", default="cpu", help="offline: cpu, cuda or cuda:N")
    add_server_arguments(parser, required=False)
    add_json_flag(parser, '{"suggestions": [...]}')


def format_suggestions(items: list[dict]) -> str:
    rows = [("frame", "camera", "score", "reason")] + [
        (str(s["frame"]), s["camera"], f"{s['score']:.3f}", s["reason"]) for s in items]
    widths = [max(len(row[i]) for row in rows) for i in range(3)]
    return "\n".join("  ".join([*(c.ljust(w) for c, w in zip(row[:3], widths)), row[3]]).rstrip() for row in rows)


def offline(args: argparse.Namespace) -> list[dict]:
    from crossview.suggest import suggest_views
    from crossview.train.checkpoint import load_checkpoint

    folder = Path(args.run)
    checkpoint = folder / "checkpoint.pt"
    if not checkpoint.is_file():
        raise FileNotFoundError(f"run {folder}: no checkpoint.pt (a run folder of crossview train, compare or pull)")
    state = load_checkpoint(checkpoint)
    rig = Path(args.rig or state["spec"].get("rig", ""))
    if not (rig / "rig.json").is_file():
        raise FileNotFoundError(f"--rig: {rig} has no rig.json (the run's spec names {state['spec'].get('rig')!r}; "
                                "give the rig folder with --rig)")
    return [s.as_dict() for s in suggest_views(state, rig, count=args.count, device=args.device)]


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.count <= MAX_COUNT:
        raise UsageError(f"--count: expected 1 to {MAX_COUNT}, got {args.count}")
    if args.server:
        if not args.run.isdigit() or int(args.run) < 1:
            raise UsageError(f"run: with --server, expected a run id >= 1, got {args.run!r}")
        with client(args) as cv:
            items = cv.suggestions(int(args.run), args.count)["suggestions"]
    else:
        items = offline(args)
    if args.json:
        print_json({"suggestions": items})
    else:
        print(format_suggestions(items))
    return 0
