"""Bearer tokens: only the sha256 of a token is stored; the token itself is shown once."""
from __future__ import annotations

import hashlib
import secrets

from sqlalchemy import func, select, update
from sqlalchemy.exc import IntegrityError

from server.store.db import Database
from server.core.domain import Conflict, Invalid, TokenInfo
from server.store.models import TOKEN_ROLES, Token, utcnow

PREFIX = "cv_"


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def _info(row: Token) -> TokenInfo:
    return TokenInfo(row.id, row.name, row.role, row.created_at)


class TokenStore:
    def __init__(self, db: Database):
        self.db = db

    def create(self, name: str, role: str) -> tuple[TokenInfo, str]:
        """A new token: its record and the token itself (printed once, never stored)."""
        if role not in TOKEN_ROLES:
            raise Invalid(f"role: expected one of {', '.join(TOKEN_ROLES)}, got {role!r}")
        token = PREFIX + secrets.token_urlsafe(32)
        try:
            with self.db.write() as s:
                row = Token(name=name, role=role, token_hash=hash_token(token), created_at=utcnow())
                s.add(row)
                s.flush()
                return _info(row), token
        except IntegrityError:
            raise Conflict(f"name: a token named {name!r} exists") from None

    def authenticate(self, token: str) -> TokenInfo | None:
        with self.db.read() as s:
            row = s.scalars(select(Token).where(Token.token_hash == hash_token(token),
                                                Token.revoked_at.is_(None))).one_or_none()
            return _info(row) if row else None

    def revoke(self, name: str) -> bool:
        with self.db.write() as s:
            return s.execute(update(Token).where(Token.name == name, Token.revoked_at.is_(None))
                             .values(revoked_at=utcnow())).rowcount == 1

    def count_active(self) -> int:
        with self.db.read() as s:
            return s.scalar(select(func.count()).select_from(Token).where(Token.revoked_at.is_(None)))

    def list(self) -> list[TokenInfo]:
        with self.db.read() as s:
            return [_info(r) for r in s.scalars(select(Token).where(Token.revoked_at.is_(None)).order_by(Token.id))]
