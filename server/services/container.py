"""What one running app holds: settings, database, blob store and the stores over them."""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from crossview.server.store.blobs import BlobStore
from crossview.server.store.db import Database
from crossview.server.core.settings import Settings
from crossview.server.store.rigs import RigStore
from crossview.server.store.runs import RunStore
from crossview.server.store.tokens import TokenStore

if TYPE_CHECKING:
    from crossview.server.services.access import AccessGate
    from crossview.server.services.check_runner import CheckRunner


@dataclass
class Services:
    settings: Settings
    db: Database
    blobs: BlobStore
    rigs: RigStore
    runs: RunStore
    tokens: TokenStore
    checks: "CheckRunner | None" = None
    access: "AccessGate | None" = None  # set by the app's start-up; None answers every tokenless request 401

    @classmethod
    def open(cls, settings: Settings) -> "Services":
        """Create the data folder, migrate the database to head, open the stores."""
        from crossview.server.store.db import upgrade

        settings.data_dir.mkdir(parents=True, exist_ok=True)
        upgrade(settings.resolved_database_url)
        db = Database(settings.resolved_database_url, busy_timeout_ms=settings.sqlite_busy_timeout_ms)
        blobs = BlobStore(settings.blob_dir)
        return cls(settings, db, blobs, RigStore(db, blobs), RunStore(db), TokenStore(db))

    def start_background(self) -> None:
        """The app's background work (checks); commands that only touch the store skip it."""
        from crossview.server.services.check_runner import CheckRunner

        self.checks = CheckRunner(self)

    def close(self) -> None:
        if self.checks is not None:
            self.checks.close()
        self.db.dispose()
