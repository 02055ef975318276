"""Run the crossview service: ``crossview serve [--host H] [--port P] [--data-dir D]``.

SQLite at ``<data dir>/crossview.db`` unless CROSSVIEW_DATABASE_URL (or --database-url) names
another database; the database is migrated to head before the server answers. Without any
token (``crossview token create``) the server binds only a loopback address.
"""
from __future__ import annotations

import argparse
import ipaddress
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default=None, help="address to bind (default 127.0.0.1, or CROSSVIEW_HOST)")
    parser.add_argument("--port", type=int, default=None, help="port (default 8000, or CROSSVIEW_PORT)")
    parser.add_argument("--data-dir", default=None, help="data folder (default CROSSVIEW_DATA_DIR or ./crossview-data)")
    parser.add_argument("--database-url", default=None, help="SQLAlchemy URL (default CROSSVIEW_DATABASE_URL or "
                        "SQLite in the data folder)")
    parser.add_argument("--log-level", default="info", help="uvicorn log level")


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def settings_from_args(args: argparse.Namespace):
    from server.settings import Settings

    overrides = {"host": args.host, "port": args.port, "data_dir": args.data_dir, "database_url": args.database_url}
    return Settings(**{k: v for k, v in overrides.items() if v is not None})


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from server.app import create_app
    from server.services import Services

    settings = settings_from_args(args)
    services = Services.open(settings)  # migrates; the app's start-up then finds head
    try:
        tokens = services.tokens.count_active()
    finally:
        services.close()
    if tokens == 0 and not is_loopback(settings.host):
        print(f"crossview serve: error: refusing to bind {settings.host}: the server has no token, so anyone who "
              f"reaches it could use it. Create one first (crossview token create NAME --role user), or bind "
              f"127.0.0.1.", file=sys.stderr)
        return 2
    print(f"crossview serve: http://{settings.host}:{settings.port} (database {services.db.backend}, "
          f"data {settings.data_dir})", file=sys.stderr, flush=True)
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level=args.log_level)
    return 0
