"""What the subcommands that speak to a crossview server share: ``--server``/``--token``, one
HTTP client, and server refusals turned into the command line's error messages.

Light at import (the command line's rule, crossview/commands/__init__.py): httpx is imported
when a client is made, inside a command's ``run``.
"""
from __future__ import annotations

import argparse
import os


class ServerError(ValueError):
    """The server refused or could not be reached; the message says what was asked and its answer.
    A ValueError, so ``crossview`` prints it as ``crossview CMD: error: ...`` and exits 2."""


def add_server_arguments(parser: argparse.ArgumentParser, *, required: bool = True) -> None:
    parser.add_argument("--server", required=required, metavar="URL",
                        help="the crossview server, e.g. http://127.0.0.1:8000")
    parser.add_argument("--token", default=os.environ.get("CROSSVIEW_TOKEN"),
                        help="a user token (`crossview token create NAME --role user`); default $CROSSVIEW_TOKEN")


def client(args: argparse.Namespace, timeout: float = 120.0):
    import httpx

    headers = {"Authorization": f"Bearer {args.token}"} if args.token else {}
    return httpx.Client(base_url=args.server.rstrip("/"), headers=headers, timeout=timeout)


def detail_of(reply) -> str:
    try:
        detail = reply.json().get("detail", reply.text)
    except ValueError:
        return reply.text[:500]
    if isinstance(detail, list):  # a refused body: one problem per item, each naming its field
        return "; ".join(f"{'.'.join(str(p) for p in item.get('loc', [])[1:])}: {item.get('msg')}"
                         if isinstance(item, dict) else str(item) for item in detail)
    return detail if isinstance(detail, str) else str(detail)


def call(http, method: str, path: str, what: str, *, ok=(200, 201, 204), **kwargs):
    """``http.request(...)``; a refusal or an unreachable server raises ServerError naming ``what``."""
    import httpx

    try:
        reply = http.request(method, path, **kwargs)
    except httpx.HTTPError as exc:
        raise ServerError(f"{what}: cannot reach {http.base_url}: {exc}") from None
    if reply.status_code not in ok:
        raise ServerError(f"{what}: the server answered {reply.status_code}: {detail_of(reply)}")
    return reply
