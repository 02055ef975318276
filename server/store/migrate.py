"""Developer helper: ``python -m crossview.server.store.migrate revision "message"`` autogenerates a migration
against a fresh SQLite database upgraded to head (so only the new difference is written)."""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from alembic import command

from crossview.server.store.db import alembic_config, upgrade


def main(argv: list[str]) -> int:
    if len(argv) not in (2, 3) or argv[0] != "revision":
        print('usage: python -m crossview.server.store.migrate revision "message" [REV_ID]', file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'db.sqlite'}"
        upgrade(url)
        command.revision(alembic_config(url), message=argv[1], autogenerate=True,
                         rev_id=argv[2] if len(argv) == 3 else None)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
