"""The worker's blob cache and rig folders, against a real server: blobs verified by hash and
shared by later runs; the materialized folder is the rig folder the library reads."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tests.server.rigdata import loaded_rig
from crossview.worker.cache import BlobCache, HashMismatch
from crossview.worker.client import ServerClient


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_materialized_folder_reads_like_the_original(api, synth_folder, tmp_path):
    from crossview.formats.rig_folder import RigFolder

    loaded_rig(api, synth_folder)
    manifest = api.get("/api/rigs/dome/manifest").json()
    client = ServerClient(api.server.url)
    cache = BlobCache(tmp_path / "cache")
    folder = cache.materialize(client, manifest, tmp_path / "rigs" / manifest["hash"])
    original, copy = RigFolder.open(synth_folder), RigFolder.open(folder)
    assert [c.to_dict() for c in copy.rig.cameras] == [c.to_dict() for c in original.rig.cameras]
    assert copy.rig.roi.to_dict() == original.rig.roi.to_dict()
    assert copy.frames() == original.frames()
    for camera in original.rig.names:
        for frame in original.frames():
            assert np.array_equal(copy.read_image(camera, frame), original.read_image(camera, frame))
            assert np.array_equal(copy.read_mask(camera, frame) > 0, original.read_mask(camera, frame) > 0)
    # A second run of the same manifest reuses the folder; another folder reuses every cached blob.
    cached = {p: p.stat().st_mtime_ns for p in (tmp_path / "cache" / "blobs").rglob("*") if p.is_file()}
    assert cache.materialize(client, manifest, folder) == folder
    cache.materialize(client, manifest, tmp_path / "again")
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "cache" / "blobs").rglob("*") if p.is_file()} == cached
    assert json.loads((folder / "rig.json").read_text())["cameras"][0]["name"] == original.rig.names[0]


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_a_blob_whose_bytes_do_not_match_its_hash_is_refused(api, synth_folder, tmp_path):
    loaded_rig(api, synth_folder)
    manifest = api.get("/api/rigs/dome/manifest").json()
    sha = manifest["images"][0]["sha256"]
    stored = api.services.blobs.path(sha)
    stored.write_bytes(stored.read_bytes()[:-1] + b"\x00")  # the server's copy is damaged
    cache = BlobCache(tmp_path / "cache")
    with pytest.raises(HashMismatch, match=f"blob {sha}: the server sent bytes hashing to"):
        cache.fetch(ServerClient(api.server.url), sha)
    assert not cache.path(sha).exists() and not any((tmp_path / "cache" / "tmp").iterdir())
    with pytest.raises(HashMismatch):
        cache.materialize(ServerClient(api.server.url), manifest, tmp_path / "rig")
    assert not (tmp_path / "rig").exists()
