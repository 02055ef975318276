"""The ``crossview`` command line. Each subcommand lives in its own module and registers here."""
from __future__ import annotations

import argparse
import sys

# (name, module, help). Each module defines add_arguments(parser) and run(args) -> int.
SUBCOMMANDS = [
    ("synth", "crossview.synth.cli", "write a synthetic multiview rig folder"),
    ("import", "crossview.importer", "make a rig folder from a calibration file and image folders"),
    ("check", "crossview.check", "per-view calibration-and-mask check: how well each view's mask is covered by the others' hull"),
    ("train", "crossview.train.cli", "train one run from a spec"),
    ("compare", "crossview.compare", "train the methods x labeled-views grid and print the paper's Table 1"),
    ("predict", "crossview.predict", "export a checkpoint's masks for every frame of every camera"),
    ("serve", "server.serve_cli", "run the service: REST API and store for rigs, masks, comparisons and runs"),
    ("token", "server.token_cli", "create, list or revoke the service's bearer tokens"),
    ("push", "crossview.commands.push", "upload a rig folder to a crossview server and print the rig's id"),
    ("pull", "crossview.commands.pull", "download a run's results (spec, metrics, recording, checkpoint, masks) from a server"),
    ("worker", "worker.cli", "claim runs from a crossview server, train them and send back their results"),
]


def build_parser() -> argparse.ArgumentParser:
    import importlib
    import importlib.util

    parser = argparse.ArgumentParser(prog="crossview", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, module, help_text in SUBCOMMANDS:
        # Subcommands land one by one; list only those whose module exists (import errors inside
        # an existing module still propagate).
        if importlib.util.find_spec(module.rsplit(".", 1)[0]) is None or importlib.util.find_spec(module) is None:
            continue
        mod = importlib.import_module(module)
        p = sub.add_parser(name, help=help_text, description=getattr(mod, "__doc__", None))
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
