"""manifest versions share their rows; blobs.recorded_at (issue 20, point 8: lifetime)

cameras, images and masks were copied whole into every manifest version (``manifest_id``); they
become rows of a rig valid for a range of its versions (``rig_id``, ``from_version``,
``to_version``, null while in the latest), so a change stores what it changes. Existing data is
converted: for each rig, version by version, a row equal to the row of the previous version for
the same key (camera name; camera and frame) is the same row carried on; a changed, added or
dropped one opens or closes a range. Every version reads the same rows as before; downgrade
writes every version's copies back.

``blobs.recorded_at``: when a write last recorded the blob (server/store/blob_gc.py leaves blobs
recorded within its grace period); existing rows take their ``created_at``.

Rows are moved by INSERT ... SELECT from a plain copy of the old table, so no value passes
through Python (JSON columns stay exactly as stored).

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-20 16:00:00.000000
"""
from __future__ import annotations

from itertools import groupby

from alembic import op
import sqlalchemy as sa


revision = '0003'
down_revision = '0002'
branch_labels = None
depends_on = None

ENTRY_TABLES = ("cameras", "images", "masks")
# Per table: the key of an entry within a version; the other columns make two versions' rows the same.
KEYS = {"cameras": ("name",), "images": ("camera", "frame"), "masks": ("camera", "frame")}
BATCH = 1000


def _quoted(columns) -> str:
    return ", ".join(f'"{c}"' for c in columns)


def _hold(table: str, suffix: str, index_column: str) -> str:
    """A plain copy of ``table`` (no constraints) to move its rows from; returns its name."""
    held = f"{table}_{suffix}"
    op.execute(f"CREATE TABLE {held} AS SELECT * FROM {table}")
    op.execute(f"CREATE INDEX ix_{held}_{index_column} ON {held} ({index_column})")
    return held


def _text(length: int):
    return lambda: sa.String(length=length)


# The columns both schemas give each table after its id and its scope (manifest_id, or rig_id
# and the version range), in order, and the constraints both give it.
COLUMNS = {
    "cameras": [("position", sa.Integer), ("name", _text(100)), ("width", sa.Integer), ("height", sa.Integer),
                ("K", sa.JSON), ("dist", sa.JSON), ("R", sa.JSON), ("t", sa.JSON)],
    "images": [("camera", _text(100)), ("frame", sa.Integer), ("blob_sha256", _text(64)),
               ("thumbnail_sha256", _text(64)), ("width", sa.Integer), ("height", sa.Integer)],
    "masks": [("camera", _text(100)), ("frame", sa.Integer), ("blob_sha256", _text(64)), ("pixels", sa.Integer),
              ("source", _text(16))],
}
CHECKS = {"cameras": [], "images": [("frame", "frame >= 0")],
          "masks": [("source", "source IN ('png', 'coco')"), ("frame", "frame >= 0")]}
BLOB_COLUMNS = {"cameras": [], "images": ["blob_sha256", "thumbnail_sha256"], "masks": ["blob_sha256"]}
CONTENT = {t: tuple(name for name, _ in COLUMNS[t] if name not in KEYS[t]) for t in COLUMNS}


def _create(table: str, shared: bool) -> None:
    """``table`` as this revision has it (``shared``) or as revision 0001 had it."""
    if shared:
        scope = [sa.Column("rig_id", sa.Integer(), nullable=False),
                 sa.Column("from_version", sa.Integer(), nullable=False),
                 sa.Column("to_version", sa.Integer(), nullable=True)]
        key = ("rig_id", *KEYS[table], "from_version")
        checks = [*CHECKS[table], ("from_version", "from_version >= 1"),
                  ("to_version", "to_version IS NULL OR to_version > from_version")]
        parents = [sa.ForeignKeyConstraint(["rig_id"], ["rigs.id"], name=op.f(f"fk_{table}_rig_id_rigs"),
                                           ondelete="CASCADE")]
        uniques = [key]
    else:
        scope = [sa.Column("manifest_id", sa.Integer(), nullable=False)]
        checks = CHECKS[table]
        if table == "cameras":
            parents = [sa.ForeignKeyConstraint(["manifest_id"], ["rig_manifests.id"],
                                               name=op.f("fk_cameras_manifest_id_rig_manifests"), ondelete="CASCADE")]
            uniques = [("manifest_id", "name"), ("manifest_id", "position")]
        else:
            parents = [sa.ForeignKeyConstraint(["manifest_id", "camera"], ["cameras.manifest_id", "cameras.name"],
                                               name=op.f(f"fk_{table}_manifest_id_camera_cameras"), ondelete="CASCADE")]
            uniques = [("manifest_id", "camera", "frame")]
    op.create_table(
        table, sa.Column("id", sa.Integer(), nullable=False), *scope,
        *[sa.Column(name, kind(), nullable=False) for name, kind in COLUMNS[table]],
        *[sa.CheckConstraint(rule, name=op.f(f"ck_{table}_{name}")) for name, rule in checks],
        *[sa.ForeignKeyConstraint([c], ["blobs.sha256"], name=op.f(f"fk_{table}_{c}_blobs"), ondelete="RESTRICT")
          for c in BLOB_COLUMNS[table]],
        *parents,
        sa.PrimaryKeyConstraint("id", name=op.f(f"pk_{table}")),
        *[sa.UniqueConstraint(*u, name=op.f(f"uq_{table}_{'_'.join(u)}")) for u in uniques])
    with op.batch_alter_table(table, schema=None) as batch_op:
        for column in BLOB_COLUMNS[table]:
            batch_op.create_index(batch_op.f(f"ix_{table}_{column}"), [column], unique=False)
        if shared:
            batch_op.create_index(f"ix_{table}_rig_id_to_version", ["rig_id", "to_version"], unique=False)


def _drop_entry_tables() -> None:
    for table in ("masks", "images", "cameras"):  # the old masks and images name cameras
        op.drop_table(table)  # with its indexes


def _ranges(bind, held: str, table: str):
    """(old row id, rig id, from_version, to_version) of each row that starts a range: rig by rig,
    version by version, a row equal to the previous version's row of its key carries that on."""
    manifests = bind.execute(sa.text("SELECT rig_id, version, id FROM rig_manifests ORDER BY rig_id, version")).all()
    key, content = KEYS[table], CONTENT[table]
    for rig_id, versions in groupby(manifests, key=lambda m: m[0]):
        open_rows: dict = {}  # key -> [old id, from_version, content]
        for _, version, manifest_id in versions:
            rows = bind.execute(sa.text(f"SELECT id, {_quoted(key + content)} FROM {held} WHERE manifest_id = :m"),
                                {"m": manifest_id}).all()
            seen = set()
            for row in rows:
                k, c = tuple(row[1:1 + len(key)]), tuple(row[1 + len(key):])
                seen.add(k)
                if k in open_rows and open_rows[k][2] == c:
                    continue
                if k in open_rows:
                    old_id, start, _ = open_rows.pop(k)
                    yield old_id, rig_id, start, version
                open_rows[k] = [row[0], version, c]
            for k in [k for k in open_rows if k not in seen]:
                old_id, start, _ = open_rows.pop(k)
                yield old_id, rig_id, start, version
        for old_id, start, _ in open_rows.values():
            yield old_id, rig_id, start, None


def _share(table: str, held: str) -> None:
    bind = op.get_bind()
    columns = KEYS[table] + CONTENT[table]
    insert = sa.text(f"INSERT INTO {table} (rig_id, from_version, to_version, {_quoted(columns)}) "
                     f"SELECT :rig, :start, :stop, {_quoted(columns)} FROM {held} WHERE id = :old")
    batch = []
    for old_id, rig_id, start, stop in _ranges(bind, held, table):
        batch.append({"old": old_id, "rig": rig_id, "start": start, "stop": stop})
        if len(batch) >= BATCH:
            bind.execute(insert, batch)
            batch = []
    if batch:
        bind.execute(insert, batch)


def _copy_back(table: str, held: str) -> None:
    columns = KEYS[table] + CONTENT[table]
    selected = ", ".join(f'h."{c}"' for c in columns)
    op.execute(f"INSERT INTO {table} (manifest_id, {_quoted(columns)}) "
               f"SELECT m.id, {selected} FROM {held} h "
               f"JOIN rig_manifests m ON m.rig_id = h.rig_id AND m.version >= h.from_version "
               f"AND (h.to_version IS NULL OR m.version < h.to_version) ORDER BY m.id, h.id")


def upgrade() -> None:
    held = {t: _hold(t, "0001", "manifest_id") for t in ENTRY_TABLES}
    _drop_entry_tables()
    for table in ENTRY_TABLES:
        _create(table, shared=True)
    for table in ENTRY_TABLES:
        _share(table, held[table])
        op.drop_table(held[table])
    with op.batch_alter_table('blobs', schema=None) as batch_op:
        batch_op.add_column(sa.Column('recorded_at', sa.DateTime(timezone=True), nullable=True))
    op.execute("UPDATE blobs SET recorded_at = created_at")
    with op.batch_alter_table('blobs', schema=None) as batch_op:
        batch_op.alter_column('recorded_at', existing_type=sa.DateTime(timezone=True), nullable=False)


def downgrade() -> None:
    with op.batch_alter_table('blobs', schema=None) as batch_op:
        batch_op.drop_column('recorded_at')
    held = {t: _hold(t, "0003", "rig_id") for t in ENTRY_TABLES}
    _drop_entry_tables()
    for table in ENTRY_TABLES:  # cameras first: the old images and masks name them
        _create(table, shared=False)
    for table in ENTRY_TABLES:
        _copy_back(table, held[table])
        op.drop_table(held[table])
