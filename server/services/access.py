"""Who may ask without a token: a mode fixed when the server starts (docs/security/access.md).

``open-on-loopback``: requests without a token are served, as the anonymous principal
(server/api/deps.py), only when the server is bound to a loopback address, ``--require-tokens``
(``CROSSVIEW_REQUIRE_TOKENS``) is not given, and the database has never required tokens.
Everything else is ``tokens-required``: every route but health and the docs answers 401 without
a valid token, whether or not one is active (revoking the last token never opens the server).

The database remembers (``server_flags.tokens_required``, server/store/tokens.py): it is set when
a token is first created and when a server first starts in tokens-required mode, and never
unset. An open server therefore closes for good the moment a token is created; nothing a request
does ever opens it.
"""
from __future__ import annotations

import ipaddress

from crossview.server.core.settings import Settings
from crossview.server.store.tokens import TokenStore

OPEN = "open-on-loopback"
TOKENS = "tokens-required"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


class AccessGate:
    """The server's mode and why; asked on each request without a token."""

    def __init__(self, mode: str, reason: str, tokens: TokenStore):
        self.mode = mode
        self.reason = reason
        self.tokens = tokens

    def is_open(self) -> bool:
        """True while a request without a token is served. An open server reads the database's
        flag each time (a token created meanwhile closes it, for good); a closed one never does."""
        if self.mode != OPEN:
            return False
        required = self.tokens.tokens_required()
        if required is None:
            return True
        self.mode, self.reason = TOKENS, _remembered(required)
        return False


def decide(settings: Settings, tokens: TokenStore) -> AccessGate:
    """The mode for a server on ``settings.host``; a tokens-required start is remembered by the database."""
    if not is_loopback(settings.host):
        reason, why = f"bound to {settings.host}, not a loopback address", f"a server started on {settings.host}"
    elif settings.require_tokens:
        reason, why = "--require-tokens", "a server started with --require-tokens"
    else:
        required = tokens.tokens_required()
        if required is None:
            return AccessGate(OPEN, f"no token needed: bound to loopback {settings.host}, no token was ever created "
                                    f"on this database and --require-tokens was not given", tokens)
        return AccessGate(TOKENS, _remembered(required), tokens)
    tokens.require_tokens(why)
    return AccessGate(TOKENS, reason, tokens)


def _remembered(required) -> str:
    since, why = required
    return f"this database has required tokens since {since:%Y-%m-%d %H:%M:%S} UTC: {why}"
