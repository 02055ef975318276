"""A run's predicted masks: one zip blob, ``crossview predict``'s output folder (``masks/<camera>/
<frame>.png``, 0/255, and ``predictions.json``, COCO with compressed RLE), computed by the worker
at the end of a run, where the model is, and named by the run's result under
``predictions_sha256``. The server never loads a model (docs/architecture.md "The pieces": no training in server/)."""
from __future__ import annotations

from crossview.server.store.blobs import BlobStore, StagedBlob
from crossview.server.store.db import Database
from crossview.server.store.common import record_blobs

PREDICTIONS_KEY = "predictions_sha256"


def store_predictions(db: Database, blobs: BlobStore, staged: StagedBlob) -> str:
    """Publish a predictions zip (row and file, all or nothing); returns the sha256 the result names."""
    with blobs.publishing([staged]):
        with db.write() as s:
            record_blobs(s, [staged])
    return staged.sha256


def predictions_blob(result: dict | None) -> str | None:
    return (result or {}).get(PREDICTIONS_KEY)
