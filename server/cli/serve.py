"""Run the crossview service: ``crossview serve [--host H] [--port P] [--data-dir D] [--workers N] [--gpus 0,1] [--live]``.

SQLite at ``<data dir>/crossview.db`` unless CROSSVIEW_DATABASE_URL (or --database-url) names
another database; the database is migrated to head before the server answers. Its access mode
is fixed here and printed (server/services/access.py): open on loopback only while the database
never required tokens and ``--require-tokens`` is not given. Without any token (``crossview token
create``) the server binds only a loopback address. The access log goes through
server/core/redaction.py: no token reaches it.
"""
from __future__ import annotations

import argparse
import copy
import signal
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default=None, help="address to bind (default 127.0.0.1, or CROSSVIEW_HOST)")
    parser.add_argument("--port", type=int, default=None, help="port (default 8000, or CROSSVIEW_PORT)")
    parser.add_argument("--data-dir", default=None, help="data folder (default CROSSVIEW_DATA_DIR or ./crossview-data)")
    parser.add_argument("--database-url", default=None, help="SQLAlchemy URL (default CROSSVIEW_DATABASE_URL or "
                        "SQLite in the data folder)")
    parser.add_argument("--require-tokens", action="store_true", default=None,
                        help="require a token even on loopback; the database remembers it for every later "
                             "start (default CROSSVIEW_REQUIRE_TOKENS; a non-loopback --host always requires them)")
    parser.add_argument("--log-level", default="info", help="uvicorn log level")
    parser.add_argument("--workers", type=int, default=None, help="local worker processes to start beside the "
                        "server (default 1, or one per GPU of --gpus; 0 for none); each takes its share of the cores")
    parser.add_argument("--gpus", type=_gpus, default=None, metavar="I,J,...",
                        help="pin the local workers to these GPUs, round robin: worker k sees only GPU "
                             "k mod len (CUDA_VISIBLE_DEVICES) and trains there")
    parser.add_argument("--worker-threads", type=int, default=None, help="torch threads per local worker "
                        "(default: cores / workers)")
    parser.add_argument("--live", action="store_true", default=None,
                        help="also run rerun's gRPC proxy; workers stream their runs' recordings to it as they "
                             "train, and a viewer connected to it (rerun rerun+http://HOST:PORT/proxy) sees them "
                             "live (default CROSSVIEW_LIVE)")
    parser.add_argument("--live-port", type=int, default=None, help="the proxy's port (default 9876, or "
                        "CROSSVIEW_LIVE_PORT)")
    parser.add_argument("--live-host", default=None, help="the address the proxy binds (default 127.0.0.1 whatever "
                        "--host says, or CROSSVIEW_LIVE_HOST): the proxy has no token")
    parser.add_argument("--allowed-host", action="append", default=[], metavar="NAME[:PORT]",
                        help="a Host name besides 127.0.0.1, localhost and [::1] that clients and browsers may reach "
                             "the server by (repeat; added to CROSSVIEW_ALLOWED_HOSTS)")
    parser.add_argument("--allowed-origin", action="append", default=[], metavar="SCHEME://NAME[:PORT]",
                        help="a page origin besides the server's own that may send writes, e.g. a TLS proxy's "
                             "(repeat; added to CROSSVIEW_ALLOWED_ORIGINS)")


def _gpus(text: str) -> list[int]:
    from crossview.server.cli.local_workers import parse_gpus

    try:
        return parse_gpus(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def local_worker_count(args: argparse.Namespace) -> int:
    """--workers, or one per GPU of --gpus; ValueError when the two disagree (a GPU left idle, or none to pin to)."""
    gpus = getattr(args, "gpus", None)
    count = args.workers if args.workers is not None else (len(gpus) if gpus else 1)
    if count < 0 or count > 256:
        raise ValueError(f"--workers {count}: expected 0 to 256")
    if gpus and count == 0:
        raise ValueError("--gpus needs local workers to pin (--workers is 0)")
    if gpus and count < len(gpus):
        raise ValueError(f"--workers {count} cannot use the {len(gpus)} GPUs of --gpus "
                         f"{','.join(map(str, gpus))}: give --workers {len(gpus)} (or more, shared round robin)")
    return count


def settings_from_args(args: argparse.Namespace):
    from crossview.server.core.settings import Settings

    overrides = {"host": args.host, "port": args.port, "data_dir": args.data_dir, "database_url": args.database_url,
                 "live": getattr(args, "live", None), "live_port": getattr(args, "live_port", None),
                 "live_host": getattr(args, "live_host", None),
                 "require_tokens": getattr(args, "require_tokens", None)}
    settings = Settings(**{k: v for k, v in overrides.items() if v is not None})
    from crossview.server.core.origins import check_allowed_host, normal_origin

    hosts = [check_allowed_host(h) for h in getattr(args, "allowed_host", [])]  # ValueError names a bad one
    origins = [normal_origin(o) for o in getattr(args, "allowed_origin", [])]
    return settings.model_copy(update={"allowed_hosts": settings.allowed_hosts + hosts,
                                       "allowed_origins": settings.allowed_origins + origins})


def log_config() -> dict:
    """uvicorn's logging with every line through server/core/redaction.py (no token in the access log)."""
    from uvicorn.config import LOGGING_CONFIG

    config = copy.deepcopy(LOGGING_CONFIG)
    config.setdefault("filters", {})["redact"] = {"()": "crossview.server.core.redaction.RedactSecrets"}
    for handler in config["handlers"].values():
        handler.setdefault("filters", []).append("redact")
    return config


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from crossview.server.api.app import create_app
    from crossview.server.cli.local_workers import TOKEN_PREFIX
    from crossview.server.services import access
    from crossview.server.services.container import Services

    try:
        args.workers = local_worker_count(args)
        settings = settings_from_args(args)
    except ValueError as exc:  # bad --workers/--gpus, --allowed-host or --allowed-origin, or setting (pydantic's ValidationError)
        print(f"crossview serve: error: {exc}", file=sys.stderr)
        return 2
    services = Services.open(settings)  # migrates; the app's start-up then finds head
    try:
        revoke_stale_local_tokens(services.tokens)
        tokens = sum(1 for t in services.tokens.list() if not t.name.startswith(TOKEN_PREFIX))
        if tokens == 0 and not access.is_loopback(settings.host):
            print(f"crossview serve: error: refusing to bind {settings.host}: the server has no token, so nobody "
                  f"could use it. Create one first (crossview token create NAME --role user), or bind "
                  f"127.0.0.1.", file=sys.stderr)
            return 2
        mode = access.decide(settings, services.tokens)  # a tokens-required start is remembered now
    finally:
        services.close()
    print(f"crossview serve: http://{settings.host}:{settings.port} (database {services.db.backend}, "
          f"data {settings.data_dir})", file=sys.stderr, flush=True)
    none_left = "" if tokens or mode.mode == access.OPEN else \
        "; no active token: every request answers 401 until `crossview token create` makes one"
    print(f"crossview serve: access: {mode.mode} ({mode.reason}){none_left}", file=sys.stderr, flush=True)
    try:
        proxy = start_live_proxy(settings)
    except RuntimeError as exc:
        print(f"crossview serve: error: --live: {exc}", file=sys.stderr)
        return 2
    # uvicorn stops on SIGTERM and then raises the signal again, which by default ends the process
    # before any `finally` below: stop as on Ctrl-C instead, so the local workers and the live
    # proxy are stopped with the server.
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        workers = start_local_workers(args, settings, mode.mode == access.TOKENS)
        try:
            uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level=args.log_level,
                        log_config=log_config())
        finally:
            stop_local_workers(workers, settings)
    finally:
        if proxy is not None:
            proxy.stop()
    return 0


def _exit_on_sigterm(signum, frame):
    raise SystemExit(0)


def start_live_proxy(settings):
    """``--live``: rerun's gRPC proxy on the server's address (server/services/live_proxy.py); None without it."""
    if not settings.live:
        return None
    from crossview.server.core.origins import OriginRules
    from crossview.server.services.live_proxy import LiveProxy

    settings.data_dir.mkdir(parents=True, exist_ok=True)
    # Loopback unless asked (--live-host): the proxy has no token. Pages of the server's own names
    # (its /viewer/ among them) may read it in a browser, no other (docs/security/origins.md).
    proxy = LiveProxy(settings.live_host or "127.0.0.1", settings.live_port, memory_limit=settings.live_memory_limit,
                      log_path=settings.data_dir / "live-proxy.log",
                      cors_origins=OriginRules(settings).viewer_origin_patterns(settings.port)).start()
    print(f"crossview serve: live view at {settings.live_url or proxy.url} (rerun's gRPC proxy, pid "
          f"{proxy.proc.pid}; connect a viewer with: rerun {settings.live_url or proxy.url})", file=sys.stderr, flush=True)
    return proxy


def revoke_stale_local_tokens(tokens) -> None:
    """Revoke the local workers' tokens of servers of this host that are gone (an unclean stop)."""
    from crossview.server.cli.local_workers import TOKEN_PREFIX, stale_tokens

    stale = [n for n in stale_tokens([t.name for t in tokens.list() if t.name.startswith(TOKEN_PREFIX)])
             if tokens.revoke(n)]
    if stale:
        print(f"crossview serve: revoked {len(stale)} stale local-worker token(s) of this host: {', '.join(stale)}",
              file=sys.stderr, flush=True)


def start_local_workers(args: argparse.Namespace, settings, tokens_required: bool):
    """``--workers N``: N ``crossview worker`` processes on this server (server/cli/local_workers.py)."""
    if args.workers <= 0:
        return None
    from crossview.server.cli.local_workers import LocalWorkers, client_host, gpu_of, token_name as new_token_name

    token = token_name = None
    if tokens_required:  # the local workers get a worker token of their own
        from crossview.server.services.container import Services

        services = Services.open(settings)
        try:
            token_name = new_token_name()
            token = services.tokens.create(token_name, "worker")[1]
        finally:
            services.close()
    workers = LocalWorkers(f"http://{client_host(settings.host)}:{settings.port}", args.workers,
                           settings.data_dir / "worker-cache", threads=args.worker_threads, token=token,
                           gpus=getattr(args, "gpus", None))
    workers.token_name = token_name
    pids = workers.start()
    pinned = "" if not workers.gpus else f", on GPUs {','.join(str(gpu_of(i, workers.gpus)) for i in range(len(pids)))}"
    print(f"crossview serve: {len(pids)} local worker(s), {workers.threads} thread(s) each{pinned} "
          f"(pids {' '.join(map(str, pids))})", file=sys.stderr, flush=True)
    return workers


def stop_local_workers(workers, settings) -> None:
    """SIGTERM the local workers (they checkpoint and release their runs), then revoke their token."""
    if workers is None:
        return
    workers.stop()
    if workers.token_name:
        from crossview.server.services.container import Services

        services = Services.open(settings)
        try:
            services.tokens.revoke(workers.token_name)
        finally:
            services.close()
