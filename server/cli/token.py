"""Bearer tokens of the service: ``crossview token create NAME --role user|worker``, ``list``, ``revoke NAME``,
``first-start`` (server/cli/first_start.py).

The token is printed once, on create; the server keeps only its sha256. Clients send it as
``Authorization: Bearer <token>``. A worker token reaches only the worker endpoints.
"""
from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    create = sub.add_parser("create", help="create a token and print it (once)")
    create.add_argument("name")
    create.add_argument("--role", choices=("user", "worker"), default="user")
    sub.add_parser("list", help="list the tokens (names and roles, never the tokens)")
    revoke = sub.add_parser("revoke", help="revoke a token by name")
    revoke.add_argument("name")
    from crossview.server.cli import first_start

    first_start.add_arguments(sub.add_parser(
        "first-start", help="on a database that never had a token: create a user and a worker token and print "
                            "them (once; docker-compose.yml, deploy/k8s/)"))
    for p in (create, *sub.choices.values()):
        if not any(a.dest == "data_dir" for a in p._actions):
            p.add_argument("--data-dir", default=None, help="data folder (default CROSSVIEW_DATA_DIR)")
            p.add_argument("--database-url", default=None, help="database (default CROSSVIEW_DATABASE_URL)")


def run(args: argparse.Namespace) -> int:
    from crossview.server.core.domain import Conflict, DomainError
    from crossview.server.services.container import Services
    from crossview.server.core.settings import Settings

    overrides = {"data_dir": args.data_dir, "database_url": args.database_url}
    services = Services.open(Settings(**{k: v for k, v in overrides.items() if v is not None}))
    try:
        if args.action == "first-start":
            from crossview.server.cli import first_start

            return first_start.run(args, services)
        if args.action == "create":
            try:
                info, token = services.tokens.create(args.name, args.role)
            except DomainError as exc:
                print(f"crossview token: error: {exc.detail}", file=sys.stderr)
                # The CLI's convention (docs/cli.md): 2 is a usage error (a bad name or role), 1 a
                # request that cannot be done now (the name is taken).
                return 1 if isinstance(exc, Conflict) else 2
            print(f"created {info.role} token {info.name!r}; it is shown only now:", file=sys.stderr)
            print(token)
        elif args.action == "list":
            for info in services.tokens.list():
                print(f"{info.name}\t{info.role}\t{info.created_at:%Y-%m-%d %H:%M}")
        else:
            if not services.tokens.revoke(args.name):
                print(f"crossview token: error: no active token named {args.name!r}", file=sys.stderr)
                return 1
            print(f"revoked {args.name!r}", file=sys.stderr)
    finally:
        services.close()
    return 0
