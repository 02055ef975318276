"""runs.lost_attempts (issue 20, point 8: max_attempts)

How many of a run's attempts lost their worker (the lease lapsed) since it was queued or retried;
the lease sweeper fails the run once it reaches the server's CROSSVIEW_MAX_ATTEMPTS instead of
requeueing it forever (server/core/run_states.py, the ``abandon`` move). Existing runs start at 0:
the claim log holds how their past attempts ended, but a count from before this migration would
fail a queued run at its next lapse without a user having seen why.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-20 18:40:00.000000
"""
from __future__ import annotations

from alembic import op
import sqlalchemy as sa


revision = '0004'
down_revision = '0003'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('runs') as batch:
        batch.add_column(sa.Column('lost_attempts', sa.Integer(), server_default='0', nullable=False))
        batch.create_check_constraint(op.f('ck_runs_lost_attempts'), 'lost_attempts >= 0')


def downgrade() -> None:
    with op.batch_alter_table('runs') as batch:
        batch.drop_constraint(op.f('ck_runs_lost_attempts'), type_='check')
        batch.drop_column('lost_attempts')
