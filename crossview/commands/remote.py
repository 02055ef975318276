"""What the subcommands that speak to a crossview server share: ``--server``/``--token``, the
client (crossview.client) they speak through, and ``--json``.

Light at import (the command line's rule, crossview/commands/__init__.py): crossview.client
imports httpx only when a Client is made, inside a command's ``run``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys


def add_server_arguments(parser: argparse.ArgumentParser, *, required: bool = True) -> None:
    parser.add_argument("--server", required=required, metavar="URL",
                        help="the crossview server, e.g. http://127.0.0.1:8000")
    parser.add_argument("--token", default=os.environ.get("CROSSVIEW_TOKEN"),
                        help="a user token (`crossview token create NAME --role user`); default $CROSSVIEW_TOKEN")


def add_json_flag(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--json", action="store_true",
                        help=f"print {what} as one JSON document on stdout (and nothing else there)")


def client(args: argparse.Namespace, timeout: float = 120.0):
    from crossview.client import Client

    # "" (an empty $CROSSVIEW_TOKEN) sends no token, as before.
    return Client(args.server, token=args.token or "", timeout=timeout)


def print_json(document) -> None:
    """One JSON document on stdout, the only thing printed there under ``--json``."""
    json.dump(document, sys.stdout, indent=2)
    sys.stdout.write("\n")
