"""``crossview token first-start``: the tokens of a new deployment, made once (docker-compose.yml,
deploy/k8s/).

On a database that never required tokens (no token was ever created in it, nor ``--require-tokens``
given) it creates a user token (``--user``, default ``admin``) and a worker token (``--worker``,
default ``workers``), prints the user token to stdout, which is the deployment's log (``docker
compose logs server``, ``kubectl logs``), and writes the worker token to ``--worker-token-file``
(where the workers read it), or prints it too when no file is given. Every later start finds the
database requiring tokens and creates nothing and prints no token; so a volume that is kept keeps
its tokens, and a secret is in the log of the first start only. Revoke the printed user token
once you made your own (``crossview token create NAME --role user``) if the log is kept.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--user", default="admin", help="the first user token's name (default admin)")
    parser.add_argument("--worker", default="workers", help="the worker token's name (default workers)")
    parser.add_argument("--worker-token-file", default=None, metavar="PATH",
                        help="write the worker token here (mode 0600, replaced at once, never half-written) "
                             "instead of printing it")


class SecretFile:
    """The worker token's file, opened before any token is made (a path that cannot be written
    fails first, leaving the database as it was) and put in place whole by :meth:`commit`: a
    worker polling the file never reads half a token."""

    def __init__(self, path: Path):
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        self.fd = os.open(self.tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)

    def commit(self, text: str) -> None:
        with os.fdopen(self.fd, "w") as out:
            out.write(text + "\n")
        os.replace(self.tmp, self.path)

    def discard(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass
        self.tmp.unlink(missing_ok=True)


def run(args: argparse.Namespace, services) -> int:
    from crossview.names import InvalidName, check_name
    from crossview.server.core.domain import Conflict

    try:
        check_name(args.user, "--user")
        check_name(args.worker, "--worker")
    except InvalidName as exc:
        print(f"crossview token: error: {exc}", file=sys.stderr)
        return 2
    if args.user == args.worker:
        print(f"crossview token: error: --user and --worker are both {args.user!r}", file=sys.stderr)
        return 2
    file = Path(args.worker_token_file) if args.worker_token_file else None
    tokens = services.tokens
    if tokens.tokens_required() is not None:
        return later_start(tokens, file)
    try:
        secret = SecretFile(file) if file is not None else None
    except OSError as exc:
        print(f"crossview token: error: --worker-token-file {file}: {exc.strerror or exc}; no token created",
              file=sys.stderr)
        return 1
    try:
        _, worker = tokens.create(args.worker, "worker")
    except Conflict:  # another first start won the race: it made and printed the tokens
        if secret is not None:
            secret.discard()
        return later_start(tokens, file)
    except BaseException:
        if secret is not None:
            secret.discard()
        raise
    if secret is not None:
        secret.commit(worker)
    _, user = tokens.create(args.user, "user")
    print(f"crossview token: first start: created worker token {args.worker!r}"
          + (f", written to {file}" if file else f": {worker}"), flush=True)
    print(f"crossview token: first start: created user token {args.user!r} (shown only in this first "
          f"start's log; revoke it once you made your own): {user}", flush=True)
    return 0


def later_start(tokens, file: Path | None) -> int:
    from crossview.server.cli.local_workers import TOKEN_PREFIX

    names = [t.name for t in tokens.list() if not t.name.startswith(TOKEN_PREFIX)]
    print(f"crossview token: first start: done before (the database requires tokens; {len(names)} active): "
          "no token created", file=sys.stderr, flush=True)
    if file is not None and not (file.is_file() and file.read_text().strip()):
        print(f"crossview token: warning: {file} holds no worker token, and the workers wait for it: make one "
              f"with `crossview token create NAME --role worker > {file}`", file=sys.stderr, flush=True)
    return 0
