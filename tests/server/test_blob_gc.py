"""The blob collector (server/store/blob_gc.py) on a store, on SQLite and Postgres: what names a
blob, the grace period, the hold file, a dead collector's trash. The same against real server
processes: tests/security/test_lifetime.py."""
from __future__ import annotations

import os
import time

from crossview.server.store.blob_gc import BlobCollector, blob_columns
from crossview.server.store.common import record_blobs


def publish(services, data: bytes, *, age: float = 0.0) -> str:
    """A blob with its row and nothing naming it, its file ``age`` seconds old."""
    staged = services.blobs.stage_bytes(data, "application/octet-stream")
    with services.blobs.publishing([staged]), services.db.write() as s:
        record_blobs(s, [staged])
    if age:
        then = time.time() - age
        os.utime(services.blobs.path(staged.sha256), (then, then))
    return staged.sha256


def backdate_rows(services, seconds: float) -> None:
    from datetime import timedelta

    from sqlalchemy import update

    from crossview.server.store.models import Blob, utcnow

    with services.db.write() as s:
        s.execute(update(Blob).values(recorded_at=utcnow() - timedelta(seconds=seconds)))


def test_every_column_that_names_a_blob_is_checked():
    assert sorted(f"{c.table.name}.{c.name}" for c in blob_columns()) == [
        "checkpoints.blob_sha256", "images.blob_sha256", "images.thumbnail_sha256", "masks.blob_sha256",
        "masks.ignore_sha256", "recording_chunks.blob_sha256"]


def test_only_old_blobs_nothing_names_go(services):
    collector = BlobCollector(services.db, services.blobs, grace_seconds=60)
    old, young, recorded = publish(services, b"old", age=120), publish(services, b"young"), \
        publish(services, b"re-recorded", age=120)
    backdate_rows(services, 120)
    with services.db.write() as s:  # recorded again just now (an upload of the same bytes committing)
        record_blobs(s, [services.blobs.stage_bytes(b"re-recorded", "application/octet-stream")])
    assert collector.collect().removed == [old]
    assert not services.blobs.exists(old) and services.blobs.exists(young) and services.blobs.exists(recorded)
    assert services.rigs.blob_media_type(old) is None and services.rigs.blob_media_type(young) is not None


def test_nothing_goes_while_the_hold_file_exists(services):
    collector = BlobCollector(services.db, services.blobs, grace_seconds=60)
    old = publish(services, b"old", age=120)
    backdate_rows(services, 120)
    (services.blobs.root / ".hold").touch()
    assert collector.collect().removed == []
    (services.blobs.root / ".hold").unlink()
    assert collector.collect().removed == [old]


def name_in_a_rig(services, image: str, thumbnail: str) -> None:
    import numpy as np

    from crossview.geometry import Camera
    from crossview.server.core.domain import ImageEntry
    from crossview.server.store.rigs import ManifestChange

    rig = services.rigs.create("r")
    camera = Camera(name="cam00", K=np.array([[10.0, 0, 2], [0, 10.0, 1.5], [0, 0, 1]]), R=np.eye(3),
                    t=np.zeros(3), width=4, height=3)
    services.rigs.commit(rig.id, 1, ManifestChange("frames", cameras=[camera],
                                                   set_images=[ImageEntry("cam00", 0, image, thumbnail, 4, 3)]))


def test_a_dead_collector_s_trash_is_settled_by_a_later_pass(services):
    named, thumbnail, unnamed = (publish(services, data) for data in (b"named", b"thumb", b"unnamed"))
    name_in_a_rig(services, named, thumbnail)
    taken = {named: services.blobs.take(named), unnamed: services.blobs.take(unnamed)}  # then it died
    # A trash entry renamed in within the grace period may be another collector's, mid-pass: left.
    BlobCollector(services.db, services.blobs, grace_seconds=60).collect()
    assert all(path.exists() for path in taken.values())
    time.sleep(1.0)
    BlobCollector(services.db, services.blobs, grace_seconds=0.5).collect()
    assert not any(path.exists() for path in taken.values())
    assert services.blobs.read_bytes(named) == b"named" and not services.blobs.exists(unnamed)
    assert services.blobs.exists(thumbnail)
