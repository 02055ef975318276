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


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_a_class_rigs_folder_keeps_its_classes_and_class_maps(api, synth_folder, tmp_path):
    """Issue 25: a rig of several classes materializes with rig.json ``classes`` and its class
    maps as stored, which the library reads back as class ids; a one-class rig.json has none."""
    from crossview.formats.rig_folder import RigFolder
    from tests.support.mask_exports import palette_png

    rig = loaded_rig(api, synth_folder, masks=False)
    assert "classes" not in json.loads((BlobCache(tmp_path / "c1").materialize(
        ServerClient(api.server.url), api.get("/api/rigs/dome/manifest").json(), tmp_path / "one") / "rig.json")
        .read_text())
    assert api.patch(f"/api/rigs/{rig['id']}", json={"classes": ["a", "b"]}).status_code == 200
    labels = np.zeros((48, 64), np.uint8)
    labels[4:20, 4:30] = 1
    labels[22:40, 10:60] = 2
    reply = api.post(f"/api/rigs/{rig['id']}/masks", files=[("files", ("m.png", palette_png(labels), "image/png"))],
                     data={"camera": ["cam00"], "frame": ["0"]})
    assert reply.status_code == 200, reply.text
    manifest = api.get("/api/rigs/dome/manifest").json()
    folder = BlobCache(tmp_path / "cache").materialize(ServerClient(api.server.url), manifest, tmp_path / "two")
    copy = RigFolder.open(folder)
    assert copy.rig.classes == ("a", "b")
    assert np.array_equal(copy.read_class_map("cam00", 0), labels)
