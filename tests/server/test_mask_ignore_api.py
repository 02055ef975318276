"""Ignored pixels over HTTP (issue 22): a PNG with ``kind=ignore`` beside a view's mask, stored as
its own blob, listed in the masks and the manifest, materialized by the worker's cache and pushed
by ``crossview push``; every refusal leaves the store exactly as it was (SQLite and Postgres)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from sqlalchemy import func, select

from crossview.server.core.domain import MaskEntry
from crossview.server.core.manifest import canonical_manifest
from crossview.server.store.models import Mask
from tests.server.rigdata import (create_rig, mask_path, png_bomb, upload_calibration, upload_frames,
                                  upload_masks)
from tests.server.snapshot import unchanged

CAMS = ["cam00", "cam01", "cam02", "cam03"]


@pytest.fixture
def framed(api, synth_folder):
    rig = create_rig(api, "dome")
    upload_calibration(api, rig["id"], synth_folder)
    upload_frames(api, rig["id"], synth_folder, CAMS, [0])
    return rig["id"]


def _png(mask: np.ndarray) -> bytes:
    return cv2.imencode(".png", mask.astype(np.uint8) * 255)[1].tobytes()


def _decoded(api, url) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(api.get(url).content, np.uint8), cv2.IMREAD_UNCHANGED)


def _band(rows=slice(10, 20)) -> np.ndarray:
    band = np.zeros((48, 64), bool)
    band[rows] = True
    return band


def _post(api, rig, files, cameras, frames, kinds=None):
    data = {"camera": cameras, "frame": [str(f) for f in frames]}
    if kinds is not None:
        data["kind"] = kinds
    return api.post(f"/api/rigs/{rig}/masks", files=[("files", (n, c, "image/png")) for n, c in files], data=data)


def test_a_mask_with_its_ignore_mask_is_listed_served_and_hashed(api, synth_folder, framed):
    subject = mask_path(synth_folder, "cam00", 0).read_bytes()
    reply = _post(api, framed, [("m.png", subject), ("void.png", _png(_band()))], ["cam00", "cam00"], [0, 0],
                  ["mask", "ignore"])
    assert reply.status_code == 200, reply.text
    assert reply.json()["masks"] == 1 and reply.json()["change"] == "masks: 1 mask(s), 1 ignore mask(s)"
    (entry,) = api.get(f"/api/rigs/{framed}/masks").json()
    assert entry["ignore_pixels"] == _band().sum() and entry["ignore_url"] == f"/api/blobs/{entry['ignore_sha256']}"
    stored = _decoded(api, entry["ignore_url"])
    assert stored.dtype == np.uint8 and set(np.unique(stored)) == {0, 255}
    np.testing.assert_array_equal(stored > 0, _band())
    # The mask stays 0/255 subject, exactly as uploaded without an ignore mask.
    np.testing.assert_array_equal(_decoded(api, entry["url"]) > 0,
                                  cv2.imread(str(mask_path(synth_folder, "cam00", 0)), cv2.IMREAD_GRAYSCALE) > 0)
    manifest = api.get(f"/api/rigs/{framed}/manifest").json()
    assert manifest["masks"][0]["ignore_sha256"] == entry["ignore_sha256"]
    # The same mask without ignore is another manifest (another hash); with it again the first.
    without = _post(api, framed, [("m.png", subject)], ["cam00"], [0]).json()
    assert without["hash"] != manifest["hash"]
    assert api.get(f"/api/rigs/{framed}/masks").json()[0]["ignore_pixels"] is None


def test_an_ignore_mask_alone_goes_beside_the_stored_mask_and_shares_the_other_rows(api, synth_folder, framed):
    plain = upload_masks(api, framed, synth_folder, CAMS, [0])
    before = {m["camera"]: m for m in api.get(f"/api/rigs/{framed}/masks").json()}
    with api.services.db.read() as s:
        rows_before = s.scalar(select(func.count()).select_from(Mask))
    reply = _post(api, framed, [("void.png", _png(_band()))], ["cam02"], [0], ["ignore"])
    assert reply.status_code == 200, reply.text
    after = {m["camera"]: m for m in api.get(f"/api/rigs/{framed}/masks").json()}
    assert after["cam02"]["sha256"] == before["cam02"]["sha256"] and after["cam02"]["ignore_pixels"] == _band().sum()
    assert {c: after[c] for c in CAMS if c != "cam02"} == {c: before[c] for c in CAMS if c != "cam02"}
    with api.services.db.read() as s:  # one row closed and one inserted: the three others are shared
        assert s.scalar(select(func.count()).select_from(Mask)) == rows_before + 1
    # An ignore mask that ignores nothing removes it: the manifest is the first one again.
    cleared = _post(api, framed, [("none.png", _png(np.zeros((48, 64), bool)))], ["cam02"], [0], ["ignore"])
    assert cleared.status_code == 200 and api.get(f"/api/rigs/{framed}/masks").json() == list(before.values())
    assert cleared.json()["hash"] == plain["hash"]


def test_a_manifest_without_ignore_masks_keeps_its_hash():
    """Ignore masks change no hash written before them: a mask without one has the entry it had."""
    plain = MaskEntry("cam00", 0, "a" * 64, 10, "png")
    assert canonical_manifest([], None, [], [plain])["masks"] == [["cam00", 0, "a" * 64]]
    ignoring = MaskEntry("cam00", 0, "a" * 64, 10, "png", "b" * 64, 3)
    assert canonical_manifest([], None, [], [ignoring])["masks"] == [["cam00", 0, "a" * 64, "b" * 64]]


@pytest.mark.parametrize("case, detail", [
    ("no mask", "files[0] (void.png): an ignore mask needs its view's mask: the rig has no mask of camera 'cam01' at "
                "frame 0 and this request gives none"),
    ("size", "files[0] (void.png): mask is 32x24, the image of camera 'cam00' frame 0 is 64x48"),
    ("bomb", "files[0] (void.png): image is 8000x8000 = 64000000 pixels, over the limit of 40000000 "
              "(CROSSVIEW_MAX_IMAGE_PIXELS)"),
    ("jpeg", "files[0] (void.png): a mask must be a PNG (JPEG compression changes its edges)"),
    ("kind", "kind[0]: expected one of mask, ignore, got 'void'"),
    ("kinds", "kind: give one kind per file or none (1 file(s), 2 kind(s))"),
    ("twice", "files[1] (void.png): an ignore mask of camera 'cam00' frame 0 is given twice"),
    ("coco", "kind[0]: files[0] (a.json) is a labeling tool's export; an ignore mask is a PNG of one camera and frame"),
])
def test_refused_ignore_masks_change_nothing(api, synth_folder, framed, case, detail):
    upload_masks(api, framed, synth_folder, ["cam00"], [0])
    files, cameras, frames, kinds = [("void.png", _png(_band()))], ["cam00"], [0], ["ignore"]
    if case == "no mask":
        cameras = ["cam01"]
    elif case == "size":
        files = [("void.png", _png(np.ones((24, 32), bool)))]
    elif case == "bomb":
        files = [("void.png", png_bomb(8000, 8000))]
    elif case == "jpeg":
        files = [("void.png", cv2.imencode(".jpg", np.zeros((48, 64), np.uint8))[1].tobytes())]
    elif case == "kind":
        kinds = ["void"]
    elif case == "kinds":
        kinds = ["ignore", "mask"]
    elif case == "twice":
        files, cameras, frames, kinds = files * 2, cameras * 2, frames * 2, kinds * 2
    elif case == "coco":
        files, cameras, frames = [("a.json", b'{"images": [], "annotations": []}')], [], []
    with unchanged(api.services):
        reply = _post(api, framed, files, cameras, frames, kinds)
    assert (reply.status_code, reply.json()["detail"]) == (422, detail)


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)  # the store's part is tested on both above
def test_the_worker_materializes_and_push_uploads_ignore_masks(api, synth_folder, tmp_path):
    """A rig folder with an ignore mask, pushed (crossview push's client), lists it; the worker's
    cache writes it back beside its mask, and the library reads the same ViewMask."""
    import shutil

    from crossview.client import Client
    from crossview.formats.rig_folder import RigFolder, write_view_mask
    from crossview.masks.types import ViewMask
    from crossview.worker.cache import BlobCache
    from crossview.worker.client import ServerClient

    folder = tmp_path / "rig"
    shutil.copytree(synth_folder, folder)
    original = RigFolder.open(folder)
    subject = original.read_mask("cam01", 1)
    write_view_mask(folder, "cam01", 1, ViewMask(subject, _band(slice(0, 9))))
    with Client(api.server.url) as cv:
        rig = cv.push(folder, "pushed")
    masks = {(m["camera"], m["frame"]): m for m in api.get(f"/api/rigs/{rig.id}/masks").json()}
    assert masks[("cam01", 1)]["ignore_pixels"] == 9 * 64
    assert all(m["ignore_pixels"] is None for k, m in masks.items() if k != ("cam01", 1))
    manifest = api.get(f"/api/rigs/{rig.id}/manifest").json()
    out = BlobCache(tmp_path / "cache").materialize(ServerClient(api.server.url), manifest,
                                                    tmp_path / "rigs" / manifest["hash"])
    copy = RigFolder.open(out)
    view = copy.read_view_mask("cam01", 1)
    np.testing.assert_array_equal(view.subject, subject)
    np.testing.assert_array_equal(view.ignore, _band(slice(0, 9)))
    assert copy.read_view_mask("cam00", 1).ignore is None and copy.frames() == original.frames()


def test_a_readers_view_mask_is_staged_with_its_ignore_blob_and_committed_whole(api, synth_folder, framed):
    """ingest.stage_view_mask: the one way a decoded ViewMask (subject, ignore) reaches the store."""
    from crossview.masks.types import ViewMask
    from crossview.server.services.ingest import stage_view_mask
    from crossview.server.store.rigs import ManifestChange

    services = api.services
    base = services.rigs.manifest(framed)
    subject = cv2.imread(str(mask_path(synth_folder, "cam01", 0)), cv2.IMREAD_GRAYSCALE) > 0
    staged = []
    try:
        entry = stage_view_mask(services, "cam01", 0, "coco", ViewMask(subject, _band()), staged)
        plain = stage_view_mask(services, "cam02", 0, "coco", ViewMask(subject, np.zeros_like(subject)), staged)
        assert len(staged) == 3 and plain.ignore_sha256 is None and plain.ignore_pixels is None
        assert (entry.pixels, entry.ignore_pixels) == (subject.sum(), _band().sum())
        services.rigs.commit(framed, base.version, ManifestChange("masks: staged", set_masks=[entry, plain]), staged)
    finally:
        for blob in staged:
            blob.discard()
    listed = {m["camera"]: m for m in api.get(f"/api/rigs/{framed}/masks").json()}
    np.testing.assert_array_equal(_decoded(api, listed["cam01"]["ignore_url"]) > 0, _band())
    assert listed["cam02"]["ignore_url"] is None


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)  # reads only: the store's part is above
def test_the_services_check_and_roi_estimate_never_carve_ignored_pixels(api, synth_folder):
    """A view whose label is erased where it is ignored carves nothing there: the other views'
    covers are at least the clean rig's (erased and not ignored, it carves them), and the ROI
    estimate takes ignored pixels as subject (the estimate of mask | ignore as a plain mask)."""
    from tests.server.rigdata import loaded_rig
    from tests.server.test_check_api import wait_for_check

    rig = loaded_rig(api, synth_folder)["id"]

    def covers():
        table = wait_for_check(api, rig)[0].json()
        return {v["camera"]: v["cover"] for v in table["views"]}

    def roi():
        body = api.post(f"/api/rigs/{rig}/roi/estimate", params={"apply": False, "frame": 0}).json()
        return np.array(body["roi"]["min"]), np.array(body["roi"]["max"])

    clean = covers()
    subject = cv2.imread(str(mask_path(synth_folder, "cam01", 0)), cv2.IMREAD_GRAYSCALE) > 0
    rows = np.flatnonzero(subject.any(axis=1))
    top = _band(slice(0, int(rows.mean())))
    erased = subject & ~top
    assert _post(api, rig, [("m.png", _png(erased))], ["cam01"], [0]).status_code == 200
    carved = covers()
    assert any(carved[c] < clean[c] for c in clean if c != "cam01")
    assert _post(api, rig, [("m.png", _png(erased | top))], ["cam01"], [0]).status_code == 200
    as_subject = roi()
    assert _post(api, rig, [("m.png", _png(erased)), ("void.png", _png(top))], ["cam01", "cam01"], [0, 0],
                 ["mask", "ignore"]).status_code == 200
    kept = covers()
    assert all(kept[c] >= clean[c] - 1e-12 for c in clean if c != "cam01"), (clean, kept)
    lo, hi = roi()
    np.testing.assert_array_equal(lo, as_subject[0])
    np.testing.assert_array_equal(hi, as_subject[1])
