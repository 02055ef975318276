"""server flags: tokens_required (issue 20, point 1: access is a mode fixed at start)

A database that had any token before this migration has required tokens (the per-request rule of
0001's code: a server with a token needed one), so it keeps requiring them: the flag is set from
the oldest token, revoked ones included.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-20 14:56:49.433545
"""
from __future__ import annotations

from alembic import op
import sqlalchemy as sa


revision = '0002'
down_revision = '0001'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('server_flags',
    sa.Column('name', sa.String(length=64), nullable=False),
    sa.Column('value', sa.String(length=255), nullable=False),
    sa.Column('set_at', sa.DateTime(timezone=True), nullable=False),
    sa.PrimaryKeyConstraint('name', name=op.f('pk_server_flags'))
    )
    op.execute("INSERT INTO server_flags (name, value, set_at) "
               "SELECT 'tokens_required', 'a token existed before migration 0002', "
               "(SELECT MIN(created_at) FROM tokens) WHERE EXISTS (SELECT 1 FROM tokens)")


def downgrade() -> None:
    op.drop_table('server_flags')
