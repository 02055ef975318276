"""The ``crossview`` command line. Each subcommand lives in its own module and registers here.

Exit status (docs/service.md "Command-line conventions"): 0 done; 2 a usage error (argparse's,
or a flag's value a command refuses: UsageError); 1 a failure (a server that does not answer or
refuses, a missing or unreadable file, bad data), one line ``crossview CMD: error: ...`` on
stderr and no traceback; 130 interrupted (Ctrl-C). ``check`` keeps 1 for its verdict, so its
failures exit 2 (its module's FAILURE_STATUS).
"""
from __future__ import annotations

import argparse
import signal
import sys

# Each module defines add_arguments(parser) and run(args) -> int and imports its heavy modules
# inside run(), so that building this parser stays light (crossview/commands/). They are plain
# imports, not names in strings, so the import-graph test sees every subcommand's edges; the
# service's and the worker's entry points are the only modules of server/ and worker/ the
# library's command line may import (docs/architecture.md "Layers").
from crossview.client.errors import ClientError
from crossview.commands import check, compare, export, import_rig, predict, pull, push, runs, suggest, synth, train
from crossview.errors import UsageError
from crossview.server.cli import serve, token
from crossview.worker import cli as worker_cli

# (name, module, help)
SUBCOMMANDS = [
    ("synth", synth, "write a synthetic multiview rig folder"),
    ("import", import_rig, "make a rig folder from a calibration file and image folders"),
    ("check", check, "per-view calibration-and-mask check: how well each view's mask is covered by the others' hull"),
    ("train", train, "train one run from a spec"),
    ("compare", compare, "train the methods x labeled-views grid and print the paper's Table 1"),
    ("predict", predict, "export a checkpoint's masks for every frame of every camera"),
    ("export", export, "write predicted masks for CVAT, Label Studio or COCO (pre-annotations for a correction round)"),
    ("suggest", suggest, "rank a trained run's unlabeled views by the expected gain of labeling them"),
    ("serve", serve, "run the service: REST API and store for rigs, masks, comparisons and runs"),
    ("token", token, "create, list or revoke the service's bearer tokens"),
    ("push", push, "upload a rig folder to a crossview server and print the rig's id"),
    ("pull", pull, "download a run's results (spec, metrics, recording, checkpoint, masks) from a server"),
    ("runs", runs, "list a server's runs (of a comparison, in a state)"),
    ("worker", worker_cli, "claim runs from a crossview server, train them and send back their results"),
]

USAGE, FAILURE, INTERRUPTED = 2, 1, 128 + signal.SIGINT


def version() -> str:
    """The installed distribution's version; the source's when crossview runs from a checkout
    that is not installed."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    try:
        return installed("crossview")
    except PackageNotFoundError:
        from crossview import __version__

        return __version__


class _Version(argparse.Action):
    """``--version``: read only when asked, so building the parser reads no package metadata."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"crossview {version()}")
        parser.exit()


# The optional dependencies' top-level modules -> the extra that installs them (pyproject.toml):
# `crossview serve` on a worker-only install names the missing extra instead of a bare traceback.
EXTRA_OF_MODULE = {"fastapi": "server", "starlette": "server", "uvicorn": "server", "sqlalchemy": "server",
                   "alembic": "server", "multipart": "server", "python_multipart": "server", "psycopg": "postgres"}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="crossview", description=__doc__.split("\n\n")[0])
    parser.add_argument("--version", action=_Version, help="print crossview's version and exit")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, mod, help_text in SUBCOMMANDS:
        p = sub.add_parser(name, help=help_text, description=mod.__doc__)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run, _failure=getattr(mod, "FAILURE_STATUS", FAILURE))
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)  # SystemExit(2) on a usage error, (0) on --help
        try:
            return int(args._run(args) or 0)
        except UsageError as exc:
            print(f"crossview {args.command}: error: {exc}", file=sys.stderr)
            return USAGE
        except (ClientError, OSError, ValueError) as exc:
            # A failure, not a bug: one line, no traceback. An OSError without a message (rare)
            # still says what it was.
            print(f"crossview {args.command}: error: {exc or type(exc).__name__}", file=sys.stderr)
            return args._failure
        except ModuleNotFoundError as exc:
            # A worker-only install running `crossview serve`: name the extra, not a traceback.
            # A usage error (2): the command needs an install this one is not.
            extra = EXTRA_OF_MODULE.get((exc.name or "").partition(".")[0])
            if extra is None:
                raise
            print(f"crossview {args.command}: error: {exc.name} is not installed; it comes with crossview's "
                  f"{extra} extra: pip install 'crossview[{extra}]'", file=sys.stderr)
            return USAGE
    except KeyboardInterrupt:
        # Ctrl-C is the user's, not a failure to explain: no traceback, the shell's 128 + SIGINT.
        print("\ncrossview: interrupted", file=sys.stderr)
        return INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
