"""crossview.client against a real ``crossview serve`` process on loopback (SQLite): typed answers,
the upload with its progress, comparisons followed to Table 1, runs, metrics, downloads and pull,
and the two errors (the API's refusal with its detail, an unreachable server). The runs are
finished over the worker routes, as a worker does (tests/worker trains real ones)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from datetime import datetime

import httpx
import pytest

import dataclasses

from crossview.client import (FINAL_STATES, RUN_STATES, ApiError, Cell, Check, Client, Comparison, Manifest, Metrics,
                              NotFound, Results, Rig, Run, Series, ServerUnreachable)
from tests.support import servers


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """One server for the module (no local workers: the tests play the worker over HTTP)."""
    root = tmp_path_factory.mktemp("client")
    with servers.serve_process(root / "data", f"sqlite:///{root / 'crossview.db'}", "--workers", "0") as url:
        yield url


@pytest.fixture(scope="module")
def rig_folder(tmp_path_factory):
    from tests.server.rigdata import write_synth_rig

    return write_synth_rig(tmp_path_factory.mktemp("synth") / "rig")


@pytest.fixture
def cv(server):
    with Client(server, token="") as client:
        yield client


class Worker:
    """The worker routes over HTTP: register, claim, post metrics, a recording chunk, a result."""

    def __init__(self, url: str, name: str):
        self.http = httpx.Client(base_url=url, timeout=60)
        reply = self.http.post("/api/worker/register", json={"name": name, "host": "h", "device": "cpu",
                                                             "torch_version": "x"})
        assert reply.status_code == 201, reply.text
        self.id = reply.json()["id"]

    def finish(self, iou: float, *, recording: bytes | None = None, state: str = "succeeded") -> int:
        claimed = self.http.post("/api/worker/claim", json={"worker": self.id})
        assert claimed.status_code == 200, claimed.text
        run, lease = claimed.json()["run"], {"worker": self.id, "attempt": claimed.json()["attempt"]}
        points = [{"name": "loss/total", "iteration": i, "value": 1.0 / (i + 1)} for i in range(5)]
        assert self.http.post(f"/api/worker/runs/{run}/metrics", json={**lease, "points": points}).status_code == 200
        if recording is not None:
            put = self.http.put(f"/api/worker/runs/{run}/recording/1", content=recording, params={**lease, "offset": 0})
            assert put.status_code == 200, put.text
        result = {"metrics": {"iou": iou, "pixel_acc": 0.9, "iou_full": iou, "pixel_acc_full": 0.9, "views": 2},
                  "per_camera": {}} if state == "succeeded" else None
        body = {**lease, "state": state, **({"result": result} if result else {"error": "it broke"})}
        done = self.http.post(f"/api/worker/runs/{run}/result", json=body)
        assert done.status_code == 200, done.text
        return run


def test_push_returns_the_rig_and_reports_progress(cv, rig_folder):
    seen = []
    rig = cv.push(rig_folder, "client-push", batch=3, progress=lambda done, total: seen.append((done, total)))
    assert isinstance(rig, Rig) and isinstance(rig.created_at, datetime)
    assert (rig.name, rig.cameras, rig.frames, rig.images, rig.masks) == ("client-push", 4, 2, 8, 8)
    assert rig.roi == json.loads((rig_folder / "rig.json").read_text())["roi"]
    # 8 images then 8 masks, 3 a request: 3+3+2 and 3+3+2.
    assert seen == [(3, 16), (6, 16), (8, 16), (11, 16), (14, 16), (16, 16)]
    assert cv.rig("client-push") == rig == cv.rig(rig.id)
    assert rig in cv.rigs()
    assert rig.raw["manifest"] == {"version": rig.manifest.version, "hash": rig.manifest.hash}


def test_a_refusal_is_an_api_error_with_the_status_and_the_apis_detail(cv):
    cv.create_rig("client-twice")
    with pytest.raises(ApiError) as refused:
        cv.create_rig("client-twice")
    assert refused.value.status == 409
    assert refused.value.detail == "name: a rig named 'client-twice' exists"  # the API's detail, as sent
    assert str(refused.value) == "create rig 'client-twice': the server answered 409: name: a rig named " \
                                 "'client-twice' exists"
    with pytest.raises(ApiError) as bad:
        cv.create_rig("not/a name")
    assert bad.value.status == 422 and isinstance(bad.value.detail, list)
    assert bad.value.message.startswith("name: ")  # names the field
    with pytest.raises(NotFound) as missing:
        cv.run(999_999)
    assert (missing.value.status, missing.value.message) == (404, "run 999999 not found")


def test_an_unreachable_server_is_server_unreachable(tmp_path):
    port = servers.free_port()
    with Client(f"http://127.0.0.1:{port}", token="", timeout=5) as client:
        with pytest.raises(ServerUnreachable) as down:
            client.rigs()
    assert down.value.url == f"http://127.0.0.1:{port}"
    assert str(down.value).startswith(f"list rigs: cannot reach http://127.0.0.1:{port}: ")
    assert not isinstance(down.value, ApiError)


def test_a_comparison_followed_to_table_1_its_runs_metrics_and_downloads(cv, server, rig_folder, tmp_path):
    rig = cv.push(rig_folder, "client-compare")
    with pytest.raises(ApiError) as bad:
        cv.compare(rig.id, methods=["no_aug"], labeled=[1, 3])
    assert bad.value.status == 422 and "labeled" in bad.value.message
    assert [c for c in cv.comparisons(rig=rig.id)] == []  # nothing half-made

    comparison = cv.compare(rig.id, methods=["no_aug", "cross"], labeled=[1, 2], name="grid",
                            base_spec={"preset": "tiny", "iterations": 5, "input_size": 32})
    assert isinstance(comparison, Comparison) and not comparison.finished
    assert (comparison.rig_id, comparison.methods, comparison.labeled) == (rig.id, ("no_aug", "cross"), (1, 2))
    assert [r.state for r in comparison.runs] == ["queued"] * 4
    listed = cv.runs(comparison=comparison.id)
    assert [r.id for r in listed] == [r.id for r in comparison.runs] and all(isinstance(r, Run) for r in listed)
    assert cv.runs(comparison=comparison.id, state="succeeded") == []
    assert [r.id for r in cv.runs(rig=rig.id)] == [r.id for r in listed] and cv.runs(rig=10**6) == []
    first = cv.run(comparison.runs[0].id)
    assert (first.spec["preset"], first.spec["iterations"], first.spec["input_size"]) == ("tiny", 5, 32)

    worker = Worker(server, "client-w")
    ious = [0.5, 0.6, 0.7]
    finished = [worker.finish(ious[0], recording=b"rrd-bytes")] + [worker.finish(i) for i in ious[1:]]
    assert [r.state for r in cv.runs(comparison=comparison.id)] == ["succeeded"] * 3 + ["queued"]
    with pytest.raises(TimeoutError):
        cv.wait(comparison.id, poll=0.05, timeout=0.2)
    failed = worker.finish(0.0, state="failed")
    changes = []
    done = cv.wait(comparison.id, poll=0.05, on_change=changes.append)
    assert done.finished and done.states == {"succeeded": 3, "failed": 1} and changes[-1] == done

    results = cv.results(comparison.id)
    assert isinstance(results, Results) and not results.complete
    assert [results.cell(r.method, r.labeled).iou for r in comparison.runs] == [*ious, None]
    assert results.cell(comparison.runs[3].method, comparison.runs[3].labeled).state == "failed"
    assert results.table == results.raw["table"] and "No aug |    0.500 |    0.700" in results.table

    metrics = cv.metrics(finished[0])
    assert isinstance(metrics, Metrics) and metrics.names == ("loss/total",)
    assert metrics["loss/total"].iteration == (0, 1, 2, 3, 4)
    assert metrics["loss/total"].value == pytest.approx([1.0 / (i + 1) for i in range(5)])
    with pytest.raises(KeyError, match="loss/total"):
        metrics["metric/iou"]

    assert cv.download_recording(finished[0], tmp_path / "run.rrd") == len(b"rrd-bytes")
    assert (tmp_path / "run.rrd").read_bytes() == b"rrd-bytes"
    with pytest.raises(NotFound):
        cv.download_recording(finished[1], tmp_path / "none.rrd")
    assert not (tmp_path / "none.rrd").exists() and list(tmp_path.glob(".none.rrd.*")) == []

    lines = []
    pulled = cv.pull(finished[0], tmp_path / "pulled", log=lines.append)
    assert pulled.run.id == finished[0] and pulled.run.state == "succeeded"
    assert sorted(pulled.files) == ["log.txt", "metrics.json", "result.json", "run.json", "run.rrd", "spec.json"]
    assert sorted(pulled.missing) == ["checkpoint", "predictions"]  # the log is there, empty
    assert pulled.missing["checkpoint"].startswith(f"run {finished[0]} ")
    assert json.loads((tmp_path / "pulled" / "result.json").read_text())["metrics"]["iou"] == 0.5
    assert lines[0] == f"run {finished[0]}: {first.method} L{first.labeled}, succeeded"
    assert cv.run(failed).error == "it broke"


def test_a_token_is_sent_and_defaults_to_crossview_token(tmp_path, monkeypatch, rig_folder):
    env = {**os.environ, "CROSSVIEW_DATA_DIR": str(tmp_path / "data"),
           "CROSSVIEW_DATABASE_URL": f"sqlite:///{tmp_path / 'crossview.db'}"}
    made = subprocess.run([sys.executable, "-m", "crossview.cli", "token", "create", "alice", "--role", "user"],
                          env=env, capture_output=True, text=True, timeout=300)
    assert made.returncode == 0, made.stderr
    token = made.stdout.strip()
    with servers.serve_process(tmp_path / "data", env["CROSSVIEW_DATABASE_URL"], "--workers", "0") as url:
        with Client(url, token="") as anonymous, pytest.raises(ApiError) as refused:
            anonymous.rigs()
        assert refused.value.status == 401
        with Client(url, token=token) as alice:
            assert alice.create_rig("tokened").name == "tokened"
        monkeypatch.setenv("CROSSVIEW_TOKEN", token)
        with Client(url) as from_env:
            assert [r.name for r in from_env.rigs()] == ["tokened"]


def test_the_models_name_every_field_the_api_documents_and_the_servers_states():
    """The dataclasses mirror the API's response models (server/api/schemas/): a field the server
    adds and the client does not name would only be in ``raw``; this says which, at once."""
    from crossview.server.api.schemas import rigs, runs
    from crossview.server.core import run_states

    pairs = [(Rig, [rigs.RigRead]), (Manifest, [rigs.ManifestRef]), (Check, [rigs.CheckRead]),
             (Run, [runs.RunRead, runs.RunListedRead]), (Comparison, [runs.ComparisonRead]),
             (Results, [runs.ResultsRead]), (Cell, [runs.ResultCell]), (Metrics, [runs.MetricsRead]),
             (Series, [runs.MetricSeriesRead])]
    for model, schemas in pairs:
        named = {f.name for f in dataclasses.fields(model)}
        documented = {name for schema in schemas for name in schema.model_fields}
        assert documented - named == set(), model.__name__
    assert RUN_STATES == run_states.STATES and FINAL_STATES == run_states.FINAL


def test_a_push_refused_midway_says_the_rig_was_made_and_what_it_holds(cv, rig_folder, tmp_path):
    import shutil

    folder = shutil.copytree(rig_folder, tmp_path / "rig")
    broken = sorted((folder / "masks" / "cam01").glob("*.png"))[0]
    broken.write_bytes(b"not a png")
    with pytest.raises(ApiError) as refused:
        cv.push(folder, "client-broken", batch=100)
    rig = cv.rig("client-broken")
    assert refused.value.status == 422 and refused.value.message  # the server names the file's problem
    assert str(refused.value).startswith("masks ")
    assert str(refused.value).endswith(f" (rig {rig.id} 'client-broken' was created and holds what was uploaded "
                                       f"before)")
    assert (rig.images, rig.masks) == (8, 0)  # the images' request went through, the masks' was refused whole
