"""masks.ignore_sha256, masks.ignore_pixels (issue 22: ignored pixels)

A view's ignored pixels (a palette PNG's void border, a "void" category: pixels no loss or metric
counts) are a 0/255 PNG blob beside its mask, never inside it: a stored mask stays 0/255 subject,
so every existing row, manifest hash and reader stays valid. Both columns are null on existing
rows (every pixel counts); a row has both or neither (ck_masks_ignore).

A mask's source may now also be a CVAT or Label Studio export (ck_masks_source: png, coco, cvat,
labelstudio), the formats crossview.masks reads.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-20 21:40:00.000000
"""
from __future__ import annotations

from alembic import op
import sqlalchemy as sa


revision = '0005'
down_revision = '0004'
branch_labels = None
depends_on = None

IGNORE_CHECK = ("(ignore_sha256 IS NULL AND ignore_pixels IS NULL) OR "
                "(ignore_sha256 IS NOT NULL AND ignore_pixels > 0)")


OLD_SOURCES = "source IN ('png', 'coco')"
NEW_SOURCES = "source IN ('png', 'coco', 'cvat', 'labelstudio')"


def upgrade() -> None:
    with op.batch_alter_table('masks') as batch:
        batch.drop_constraint(op.f('ck_masks_source'), type_='check')
        batch.create_check_constraint(op.f('ck_masks_source'), NEW_SOURCES)
        batch.add_column(sa.Column('ignore_sha256', sa.String(length=64), nullable=True))
        batch.add_column(sa.Column('ignore_pixels', sa.Integer(), nullable=True))
        batch.create_foreign_key(op.f('fk_masks_ignore_sha256_blobs'), 'blobs', ['ignore_sha256'], ['sha256'],
                                 ondelete='RESTRICT')
        batch.create_index(batch.f('ix_masks_ignore_sha256'), ['ignore_sha256'], unique=False)
        batch.create_check_constraint(op.f('ck_masks_ignore'), IGNORE_CHECK)


def downgrade() -> None:
    with op.batch_alter_table('masks') as batch:
        batch.drop_constraint(op.f('ck_masks_ignore'), type_='check')
        batch.drop_index(batch.f('ix_masks_ignore_sha256'))
        batch.drop_constraint(op.f('fk_masks_ignore_sha256_blobs'), type_='foreignkey')
        batch.drop_column('ignore_pixels')
        batch.drop_column('ignore_sha256')
        batch.drop_constraint(op.f('ck_masks_source'), type_='check')
        batch.create_check_constraint(op.f('ck_masks_source'), OLD_SOURCES)
