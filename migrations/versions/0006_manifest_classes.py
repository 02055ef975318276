"""rig_manifests.classes (issue 25: several classes)

A rig's subject class names, class id 1 first (crossview/classes.py); null on every existing row
(one class), so every manifest, its hash and every mask blob (0/255) stays what it was. A
manifest with classes stores its masks as class maps (8-bit gray PNG, 0 background, k the k-th
class) and adds ``classes`` to its canonical JSON (server/core/manifest.py).

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-21 00:45:00.000000
"""
from __future__ import annotations

from alembic import op
import sqlalchemy as sa


revision = '0006'
down_revision = '0005'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('rig_manifests') as batch:
        batch.add_column(sa.Column('classes', sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('rig_manifests') as batch:
        batch.drop_column('classes')
