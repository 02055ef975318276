"""Bearer tokens: only the sha256 of a token is stored; the token itself is shown once.

Creating a token also sets the database's ``tokens_required`` flag (``server_flags``), which is
never unset: revoking every token leaves a server that requires tokens (server/services/access.py).
"""
from __future__ import annotations

import hashlib
import secrets
from datetime import datetime

from sqlalchemy import select, update
from sqlalchemy.exc import IntegrityError

from crossview.names import name_error
from crossview.server.store.common import insert_ignoring_duplicates
from crossview.server.store.db import Database
from crossview.server.core.domain import Conflict, Invalid, TokenInfo
from crossview.server.store.models import TOKEN_ROLES, ServerFlag, Token, utcnow

PREFIX = "cv_"
TOKENS_REQUIRED = "tokens_required"


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def _info(row: Token) -> TokenInfo:
    return TokenInfo(row.id, row.name, row.role, row.created_at)


class TokenStore:
    def __init__(self, db: Database):
        self.db = db

    def create(self, name: str, role: str) -> tuple[TokenInfo, str]:
        """A new token: its record and the token itself (printed once, never stored)."""
        error = name_error(name)  # a token's name is shown in logs and revoked by: one rule for names
        if error is not None:
            raise Invalid(f"name: {error}")
        if role not in TOKEN_ROLES:
            raise Invalid(f"role: expected one of {', '.join(TOKEN_ROLES)}, got {role!r}")
        token = PREFIX + secrets.token_urlsafe(32)
        try:
            with self.db.write() as s:
                row = Token(name=name, role=role, token_hash=hash_token(token), created_at=utcnow())
                s.add(row)
                s.flush()
                _require(s, f"token {name!r} created")
                return _info(row), token
        except IntegrityError:
            raise Conflict(f"name: a token named {name!r} exists") from None

    def require_tokens(self, why: str) -> None:
        """From now on this database requires tokens, for good (the first ``why`` is kept)."""
        with self.db.write() as s:
            _require(s, why)

    def tokens_required(self) -> tuple[datetime, str] | None:
        """Since when, and why, this database requires tokens; None while it never did."""
        with self.db.read() as s:
            row = s.get(ServerFlag, TOKENS_REQUIRED)
            return None if row is None else (row.set_at, row.value)

    def authenticate(self, token: str) -> TokenInfo | None:
        with self.db.read() as s:
            row = s.scalars(select(Token).where(Token.token_hash == hash_token(token),
                                                Token.revoked_at.is_(None))).one_or_none()
            return _info(row) if row else None

    def revoke(self, name: str) -> bool:
        with self.db.write() as s:
            return s.execute(update(Token).where(Token.name == name, Token.revoked_at.is_(None))
                             .values(revoked_at=utcnow())).rowcount == 1

    def list(self) -> list[TokenInfo]:
        with self.db.read() as s:
            return [_info(r) for r in s.scalars(select(Token).where(Token.revoked_at.is_(None)).order_by(Token.id))]


def _require(session, why: str) -> None:
    insert_ignoring_duplicates(session, ServerFlag, [{"name": TOKENS_REQUIRED, "value": why[:255], "set_at": utcnow()}])
