"""The ``crossview`` command line. Each subcommand lives in its own module and registers here."""
from __future__ import annotations

import argparse
import sys

# Each module defines add_arguments(parser) and run(args) -> int and imports its heavy modules
# inside run(), so that building this parser stays light (crossview/commands/). They are plain
# imports, not names in strings, so the import-graph test sees every subcommand's edges; the
# service's and the worker's entry points are the only modules of server/ and worker/ the
# library's command line may import (docs/architecture.md "Layers").
from crossview.commands import check, compare, import_rig, predict, pull, push, synth, train
from server.cli import serve, token
from worker import cli as worker_cli

# (name, module, help)
SUBCOMMANDS = [
    ("synth", synth, "write a synthetic multiview rig folder"),
    ("import", import_rig, "make a rig folder from a calibration file and image folders"),
    ("check", check, "per-view calibration-and-mask check: how well each view's mask is covered by the others' hull"),
    ("train", train, "train one run from a spec"),
    ("compare", compare, "train the methods x labeled-views grid and print the paper's Table 1"),
    ("predict", predict, "export a checkpoint's masks for every frame of every camera"),
    ("serve", serve, "run the service: REST API and store for rigs, masks, comparisons and runs"),
    ("token", token, "create, list or revoke the service's bearer tokens"),
    ("push", push, "upload a rig folder to a crossview server and print the rig's id"),
    ("pull", pull, "download a run's results (spec, metrics, recording, checkpoint, masks) from a server"),
    ("worker", worker_cli, "claim runs from a crossview server, train them and send back their results"),
]


# The optional dependencies' top-level modules -> the extra that installs them (pyproject.toml):
# `crossview serve` on a worker-only install names the missing extra instead of a bare traceback.
EXTRA_OF_MODULE = {"fastapi": "server", "starlette": "server", "uvicorn": "server", "sqlalchemy": "server",
                   "alembic": "server", "multipart": "server", "python_multipart": "server", "psycopg": "postgres"}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="crossview", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, mod, help_text in SUBCOMMANDS:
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
    except ModuleNotFoundError as exc:
        extra = EXTRA_OF_MODULE.get((exc.name or "").partition(".")[0])
        if extra is None:
            raise
        print(f"crossview {args.command}: error: {exc.name} is not installed; it comes with crossview's "
              f"{extra} extra: pip install 'crossview[{extra}]'", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
