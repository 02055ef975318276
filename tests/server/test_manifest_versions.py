"""A run keeps the manifest it was launched on; concurrent edits never lose one another."""
from __future__ import annotations

import threading

from crossview.server.store.runs import NewRun
from tests.server.rigdata import files_of, loaded_rig, mask_path


def test_runs_keep_their_manifest_when_the_rig_is_edited(api, synth_folder):
    rig = loaded_rig(api, synth_folder)
    launched = api.services.rigs.manifest(rig["id"])
    run = api.services.runs.create([NewRun(rig["id"], launched.id, launched.hash, {}, "cross", ["cam00"])])[0]
    # Edit the rig: drop a mask, move the ROI.
    api.delete(f"/api/rigs/{rig['id']}/masks/cam01/0")
    api.patch(f"/api/rigs/{rig['id']}", json={"roi": {"min": [-2, -2, 0], "max": [2, 2, 2]}})
    current = api.get(f"/api/rigs/{rig['id']}/manifest").json()
    assert current["hash"] != launched.hash and current["version"] == launched.version + 2
    stored = api.services.runs.get(run.id)
    assert (stored.manifest_id, stored.manifest_hash) == (launched.id, launched.hash)
    old = api.get(f"/api/manifests/{stored.manifest_hash}").json()
    assert old["version"] == launched.version
    assert ("cam01", 0) in {(m["camera"], m["frame"]) for m in old["masks"]}
    assert old["roi"] == {"min": launched.roi.min.tolist(), "max": launched.roi.max.tolist()}
    # Every blob the old manifest names is still served.
    for entry in old["images"] + old["masks"]:
        assert api.get(entry["url"]).status_code == 200


def test_concurrent_edits_are_all_kept(api, synth_folder):
    """Four uploads at once: each that lost the race to a version is validated and committed again
    on the newer one, so all four land, in four versions, and none is lost."""
    rig = loaded_rig(api, synth_folder, masks=False)
    cams = ["cam00", "cam01", "cam02", "cam03"]
    replies = {}

    def upload(cam):
        replies[cam] = api.post(f"/api/rigs/{rig['id']}/masks", files=files_of([mask_path(synth_folder, cam, 0)]),
                                data={"camera": cam, "frame": "0"})

    threads = [threading.Thread(target=upload, args=(c,)) for c in cams]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert {c: r.status_code for c, r in replies.items()} == {c: 200 for c in cams}, \
        {c: r.text for c, r in replies.items()}
    assert {m["camera"] for m in api.get(f"/api/rigs/{rig['id']}/masks").json()} == set(cams)
    versions = sorted(r.json()["version"] for r in replies.values())
    assert versions == list(range(rig["manifest"]["version"] + 1, rig["manifest"]["version"] + 5))
