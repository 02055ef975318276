"""Label next, then launch, end to end on loopback with a real worker process (docs/suggest.md):
a comparison trained from two cameras' masks; the worker ranks the views to label next into the
run's result; the top view's mask is uploaded (a new manifest version); one relaunch call queues
the same comparison with that camera labeled; the worker trains it on the new manifest."""
from __future__ import annotations

from tests.server.rigdata import create_rig, upload_calibration, upload_frames, upload_masks
from tests.worker.service import TINY, wait_until_final

CAMERAS = ["cam00", "cam01", "cam02", "cam03"]


def test_suggest_upload_the_mask_and_relaunch_trains_with_it(api, synth_folder, workers):
    rig = create_rig(api, "dome")
    upload_calibration(api, rig["id"], synth_folder)
    upload_frames(api, rig["id"], synth_folder, CAMERAS, [0, 1])
    upload_masks(api, rig["id"], synth_folder, ["cam00", "cam01"], [0, 1])
    base = {k: v for k, v in TINY.items() if k not in ("name", "rig")}
    reply = api.post("/api/comparisons", json={"rig": "dome", "name": "first", "base_spec": base,
                                               "methods": ["no_aug"], "labeled": [2], "label_pool": ["cam00", "cam01"]})
    assert reply.status_code == 201, reply.text
    first = reply.json()
    (run,) = [r["id"] for r in first["runs"]]
    workers.start(api.server.url, "--exit-when-idle", "60")
    assert wait_until_final(api.services, [run]) == {run: "succeeded"}, workers.logs()

    reply = api.get(f"/api/runs/{run}/suggestions", params={"count": 100})
    assert reply.status_code == 200, reply.text
    ranked = reply.json()["suggestions"]
    # Every view without a training mask, once: the unlabeled cameras' frames, never cam00/cam01.
    assert sorted((s["camera"], s["frame"]) for s in ranked) == [(c, f) for c in ("cam02", "cam03") for f in (0, 1)]
    assert [s["score"] for s in ranked] == sorted((s["score"] for s in ranked), reverse=True)
    assert all(s["reason"] and s["thumbnail_url"] for s in ranked)
    top = ranked[0]

    upload_masks(api, rig["id"], synth_folder, [top["camera"]], [top["frame"]])
    reply = api.post(f"/api/comparisons/{first['id']}/relaunch", json={})
    assert reply.status_code == 201, reply.text
    second = reply.json()
    latest = api.get(f"/api/rigs/{rig['id']}").json()["manifest"]
    assert second["manifest_hash"] == latest["hash"] != first["manifest_hash"]
    (again,) = [r["id"] for r in second["runs"]]
    assert wait_until_final(api.services, [again]) == {again: "succeeded"}, workers.logs()
    trained = api.get(f"/api/runs/{again}").json()
    labeled = sorted(["cam00", "cam01", top["camera"]], key=CAMERAS.index)
    assert (trained["labeled_cameras"], trained["manifest_hash"], trained["spec"]["seed"]) == (
        labeled, latest["hash"], TINY["seed"])
    # The worker trained with the new camera labeled (its mask a label, no evaluation view).
    assert trained["result"]["labeled_cameras"] == labeled
    assert top["camera"] not in (trained["result"].get("per_camera") or {})
    # Its own suggestions leave out the view just labeled.
    ranked_again = api.get(f"/api/runs/{again}/suggestions", params={"count": 100}).json()["suggestions"]
    assert (top["camera"], top["frame"]) not in {(s["camera"], s["frame"]) for s in ranked_again}


def test_ranking_that_fails_loses_the_suggestions_and_never_the_run(tmp_path, caplog):
    from crossview.train.spec import ExperimentSpec
    from crossview.worker.training import rank_suggestions

    spec = ExperimentSpec(rig=str(tmp_path), labeled_count=1, device="cpu")
    assert rank_suggestions(tmp_path / "checkpoint.pt", spec) is None     # no checkpoint: none, silently
    (tmp_path / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with caplog.at_level("ERROR", logger="crossview.worker"):
        assert rank_suggestions(tmp_path / "checkpoint.pt", spec) is None
    assert "ranking the views to label next failed" in caplog.text
