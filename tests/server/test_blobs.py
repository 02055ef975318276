"""The blob store: content-addressed, staged then renamed, and undone when the transaction fails."""
from __future__ import annotations

import hashlib

import pytest

from crossview.server.store.blobs import BlobStore, BlobTooLarge


def files(store: BlobStore) -> set[str]:
    return {str(p.relative_to(store.root)) for p in store.root.rglob("*") if p.is_file()}


def test_a_blob_is_named_by_its_sha256_and_written_only_when_published(tmp_path):
    store = BlobStore(tmp_path / "blobs")
    staged = store.stage_bytes(b"hello", "text/plain")
    assert staged.sha256 == hashlib.sha256(b"hello").hexdigest() and staged.size == 5
    assert not store.exists(staged.sha256)
    with store.publishing([staged]):
        pass
    assert store.read_bytes(staged.sha256) == b"hello"
    assert files(store) == {f"{staged.sha256[:2]}/{staged.sha256[2:]}"}


def test_a_failed_transaction_removes_the_files_it_brought_and_keeps_older_ones(tmp_path):
    store = BlobStore(tmp_path / "blobs")
    old = store.stage_bytes(b"old", "text/plain")
    with store.publishing([old]):
        pass
    before = files(store)
    with pytest.raises(RuntimeError):
        with store.publishing([store.stage_bytes(b"old", "text/plain"), store.stage_bytes(b"new", "text/plain")]):
            raise RuntimeError("the database said no")
    assert files(store) == before
    assert store.read_bytes(old.sha256) == b"old"


def test_staging_stops_at_the_size_limit_and_leaves_no_temporary_file(tmp_path):
    store = BlobStore(tmp_path / "blobs")
    with pytest.raises(BlobTooLarge):
        store.stage_stream([b"x" * 600, b"x" * 600], "application/octet-stream", max_bytes=1000)
    assert files(store) == set()


@pytest.mark.parametrize("bad", ["../../etc/passwd", "ABC", "a" * 63, "g" * 64])
def test_paths_come_only_from_hex_digests(tmp_path, bad):
    with pytest.raises(ValueError, match="not a sha256"):
        BlobStore(tmp_path / "blobs").path(bad)


def test_a_failed_transaction_leaves_a_file_another_process_put_in_place_meanwhile(tmp_path):
    """Two stores on one folder, as two server processes: A creates the file, B (which A's
    bookkeeping cannot see) puts its own copy in place and commits; A's failure leaves B's file."""
    a, b = BlobStore(tmp_path / "blobs"), BlobStore(tmp_path / "blobs")
    with pytest.raises(RuntimeError):
        with a.publishing([a.stage_bytes(b"shared", "text/plain")]) as [staged]:
            with b.publishing([b.stage_bytes(b"shared", "text/plain")]):
                pass  # B's transaction commits a row naming the blob
            raise RuntimeError("A's database said no")
    assert a.read_bytes(staged.sha256) == b"shared"
    assert files(a) == {f"{staged.sha256[:2]}/{staged.sha256[2:]}"}


def test_a_file_already_there_is_replaced_by_a_fresh_copy_and_kept_when_the_transaction_fails(tmp_path):
    import os

    store = BlobStore(tmp_path / "blobs")
    with store.publishing([store.stage_bytes(b"old", "text/plain")]) as [old]:
        pass
    os.utime(store.path(old.sha256), (0, 0))  # an old file: the collector could take it
    with pytest.raises(RuntimeError):
        with store.publishing([store.stage_bytes(b"old", "text/plain")]):
            assert store.path(old.sha256).stat().st_mtime > 0  # ours now, fresh: the collector leaves it
            raise RuntimeError("the database said no")
    assert store.read_bytes(old.sha256) == b"old"
