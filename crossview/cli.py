"""The ``crossview`` command line. Each subcommand lives in its own module and registers here."""
from __future__ import annotations

import argparse
import importlib
import sys

# (name, module, help). Each module defines add_arguments(parser) and run(args) -> int and imports
# its heavy modules inside run(), so that building this parser stays light (crossview/commands/).
SUBCOMMANDS = [
    ("synth", "crossview.commands.synth", "write a synthetic multiview rig folder"),
    ("import", "crossview.commands.import_rig", "make a rig folder from a calibration file and image folders"),
    ("check", "crossview.commands.check", "per-view calibration-and-mask check: how well each view's mask is covered by the others' hull"),
    ("train", "crossview.commands.train", "train one run from a spec"),
    ("compare", "crossview.commands.compare", "train the methods x labeled-views grid and print the paper's Table 1"),
    ("predict", "crossview.commands.predict", "export a checkpoint's masks for every frame of every camera"),
    ("serve", "server.serve_cli", "run the service: REST API and store for rigs, masks, comparisons and runs"),
    ("token", "server.token_cli", "create, list or revoke the service's bearer tokens"),
    ("push", "crossview.commands.push", "upload a rig folder to a crossview server and print the rig's id"),
    ("pull", "crossview.commands.pull", "download a run's results (spec, metrics, recording, checkpoint, masks) from a server"),
    ("worker", "worker.cli", "claim runs from a crossview server, train them and send back their results"),
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="crossview", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, module, help_text in SUBCOMMANDS:
        mod = importlib.import_module(module)
        p = sub.add_parser(name, help=help_text, description=mod.__doc__)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"crossview {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
