"""``crossview serve --live``: rerun's own gRPC proxy beside the server; workers tee their runs'
recordings to it, so a client connected to it receives the iterations while the run trains.
Real processes throughout: the server, the proxy (``rerun --serve-grpc``), a worker, and a
separate client (``rerun download`` of the proxy's stream into a file, read with rerun's reader)."""
from __future__ import annotations

import logging
import shutil
import subprocess
import warnings
from pathlib import Path

import httpx
import numpy as np
import pytest

from crossview.geometry.camera import Camera
from crossview.recording import RunRecorder, ViewLog
from crossview.server.services.live_proxy import LiveProxy, rerun_binary
from tests.server.conftest import serve_process, serving
from tests.server.rigdata import loaded_rig
from tests.support.servers import free_port
from tests.worker.test_serve_workers import alive
from tests.worker.service import (expected_entities, open_recording, queue_runs, read_recording, wait_for,
                                  wait_until_final)
from crossview.worker.live import LiveProxy as WorkerLive
from crossview.worker.live import proxy_address


def chunks_of(path: Path) -> dict[str, list]:
    """{recording id: [(entity, iterations, component columns' values)]} of a (possibly still
    growing, footer-less) .rrd, read with rerun's reader from a copy."""
    from rerun.chunk import RrdReader

    copy = path.with_name(path.stem + "-copy.rrd")
    shutil.copyfile(path, copy)
    out: dict[str, list] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = RrdReader(copy)
        for store in reader.recordings():
            rows = out.setdefault(store.recording_id, [])
            for chunk in reader.stream(store=store):
                batch = chunk.to_record_batch()
                names = [n for n in batch.schema.names if n not in ("rerun.controls.RowId", "log_time", "iteration")]
                iterations = batch.column("iteration").to_pylist() if "iteration" in batch.schema.names else []
                rows.append((str(chunk.entity_path).lstrip("/"), iterations,
                             {n: batch.column(n).to_pylist() for n in names}))
    return out


def iterations_of(rows: list, entity: str) -> list[int]:
    return sorted(i for e, its, _ in rows if e == entity for i in its)


class Download:
    """``rerun download rerun+http://.../proxy``: a separate rerun client that writes all it
    receives from the proxy to a file as it arrives."""

    def __init__(self, url: str, out: Path):
        self.dir = out
        self.proc = subprocess.Popen([str(rerun_binary()), "download", url, "-o", str(out)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    @property
    def path(self) -> Path:
        return self.dir / "output.rrd"  # rerun's name when the URL names no file

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=10)


@pytest.fixture
def proxy(tmp_path):
    started = LiveProxy("127.0.0.1", free_port(), log_path=tmp_path / "proxy.log").start()
    try:
        yield started
    finally:
        started.stop()


def camera(name: str) -> Camera:
    return Camera(name=name, K=np.array([[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]]), R=np.eye(3),
                  t=np.array([0.0, 0.0, 2.0]), width=32, height=24)


def record_something(recorder: RunRecorder) -> None:
    rng = np.random.default_rng(0)
    recorder.log_rig([camera("cam00"), camera("cam01")], ((-1, -1, -1), (1, 1, 1)))
    for iteration in (1, 10, 20):
        recorder.log_scalars(iteration, {"loss/total": 1.0 / iteration, "lr": 0.001})
        recorder.log_views(iteration, [ViewLog(camera="cam01", frame=0,
                                               image=rng.integers(0, 255, (24, 32, 3), dtype=np.uint8),
                                               prediction=rng.random((24, 32)), ground_truth=rng.random((24, 32)) > 0.5)])


def test_the_file_is_the_same_with_or_without_the_live_tee_and_the_proxy_gets_it_all(tmp_path, proxy):
    download = Download(proxy.url, tmp_path / "received")
    try:
        with RunRecorder(tmp_path / "plain.rrd", "run-1") as plain:
            record_something(plain)
        with RunRecorder(tmp_path / "teed.rrd", "run-2", live_url=proxy.url) as teed:
            assert teed.streaming_live
            record_something(teed)
        wait_for(lambda: download.path.is_file() and "run-2" in chunks_of(download.path)
                 and iterations_of(chunks_of(download.path)["run-2"], "rig/cam01/image") == [1, 10, 20],
                 30, "the proxy's client to receive the teed recording")
    finally:
        download.stop()
    # Same content, chunk for chunk. Row ids, log times and the recording's start time (its
    # __properties) differ between any two recordings; the name is the run id.
    plain_rows, teed_rows = chunks_of(tmp_path / "plain.rrd")["run-1"], chunks_of(tmp_path / "teed.rrd")["run-2"]
    properties = [(e, sorted(columns)) for e, _, columns in teed_rows if e.startswith("__properties")]
    assert properties == [(e, sorted(columns)) for e, _, columns in plain_rows if e.startswith("__properties")]
    assert [r for r in plain_rows if not r[0].startswith("__properties")] == \
        [r for r in teed_rows if not r[0].startswith("__properties")]
    assert open_recording(tmp_path / "teed.rrd")[0] == ["run-2"]  # a finished file: footer written
    received = chunks_of(download.path)["run-2"]
    assert {e for e, _, _ in received} == {e for e, _, _ in teed_rows}
    assert iterations_of(received, "loss/total") == iterations_of(teed_rows, "loss/total") == [1, 10, 20]


def test_the_proxy_lets_browser_viewers_of_the_origins_it_is_given_connect_and_no_others(tmp_path):
    """The web viewer crossview serves is another origin than the proxy; rerun allows loopback
    origins only unless told, so a browser on a lab's network needs the proxy's CORS answer, and
    only for the server's own names (``crossview serve`` passes them; tests/security/test_origins.py)."""
    started = LiveProxy("127.0.0.1", free_port(), log_path=tmp_path / "proxy.log",
                        cors_origins=["http://10.20.30.40:8000", "https://lab.example.org"]).start()
    try:
        grpc_web = f"http://127.0.0.1:{started.port}/rerun.sdk_comms.v1alpha1.MessageProxyService/ReadMessages"
        for origin, allowed in (("http://10.20.30.40:8000", True), ("https://lab.example.org", True),
                                ("http://127.0.0.1:8000", True), ("https://attacker.example", False),
                                ("http://10.20.30.40:8001", False)):
            answer = httpx.options(grpc_web, headers={"Origin": origin, "Access-Control-Request-Method": "POST",
                                                      "Access-Control-Request-Headers": "content-type,x-grpc-web"})
            assert answer.status_code == 200
            assert answer.headers.get("access-control-allow-origin") == (origin if allowed else None), origin
    finally:
        started.stop()


def test_an_unreachable_proxy_is_warned_about_once_and_the_run_records_to_its_file(tmp_path, caplog):
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"  # nothing listens there
    live = WorkerLive()
    with caplog.at_level(logging.INFO, logger="crossview.worker"):
        assert live.url_for(url, run=1) is None
        assert live.url_for(url, run=2) is None
        assert live.url_for(None, run=3) is None
    warned = [r.getMessage() for r in caplog.records if "unreachable" in r.getMessage()]
    assert warned == [f"live proxy {url} is unreachable: recording to the file only (the run goes on)"]
    assert proxy_address("rerun+http://lab-server:9000/proxy") == ("lab-server", 9000)
    with pytest.raises(ValueError, match="not a rerun gRPC URL"):
        proxy_address("http://lab-server:9000")


@pytest.mark.parametrize("dropped", [True, False], ids=["dropped-by-the-worker", "left-attached"])
def test_a_proxy_that_goes_away_mid_run_costs_the_file_nothing(tmp_path, dropped):
    import time

    proxy = LiveProxy("127.0.0.1", free_port(), log_path=tmp_path / "proxy.log").start()
    started = time.perf_counter()
    with RunRecorder(tmp_path / "teed.rrd", "run-3", live_url=proxy.url) as recorder:
        recorder.log_rig([camera("cam00")], None)
        proxy.stop()
        assert not WorkerLive().check(proxy.url)
        if dropped:  # what the worker does at its next upload
            recorder.stop_live(reason="the proxy does not answer")
            assert not recorder.streaming_live
        record_something(recorder)
    # Logging, flushing and closing never waited on the dead proxy (rerun's client would wait 5 s).
    assert time.perf_counter() - started < 4
    assert iterations_of(chunks_of(tmp_path / "teed.rrd")["run-3"], "loss/total") == [1, 10, 20]
    assert open_recording(tmp_path / "teed.rrd")[0] == ["run-3"]


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_claims_name_the_live_proxy_only_when_the_server_has_one(settings):
    from tests.server.test_worker_api import claim, queue_runs as queue_bare, register

    for live, expected in ((False, None), (True, "rerun+http://127.0.0.1:9123/proxy")):
        with serving(settings.model_copy(update={"live": live, "live_port": 9123})) as api:
            queue_bare(api.services, 1)
            assert claim(api, register(api))["live_url"] == expected
    with serving(settings.model_copy(update={"live": True, "live_url": "rerun+http://viewer-host:9000/proxy"})) as api:
        queue_bare(api.services, 1)
        assert claim(api, register(api))["live_url"] == "rerun+http://viewer-host:9000/proxy"


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_serve_live_streams_iterations_to_a_viewer_while_the_run_trains(settings, synth_folder, services, workers,
                                                                        tmp_path):
    live_port = free_port()
    proxy_url = f"rerun+http://127.0.0.1:{live_port}/proxy"
    with serve_process(settings, "--workers", "0", "--live", "--live-port", str(live_port)) as url:
        download = Download(proxy_url, tmp_path / "viewer")  # connected before the run starts
        try:
            with httpx.Client(base_url=url, timeout=60) as client:
                rig = loaded_rig(client, synth_folder)
            # Long enough to be watched: 80 iterations, the loss every 10th, views every 10.
            iterations = 80
            [run] = queue_runs(services, rig, [("cross", ["cam00", "cam01"])],
                               spec={"iterations": iterations, "log_interval": 10, "eval_interval": 20,
                                     "checkpoint_interval": 20})
            worker = workers.start(url)

            def seen_while_running():
                if not download.path.is_file():
                    return None
                rows = chunks_of(download.path).get(str(run), [])
                losses = iterations_of(rows, "loss/total")
                record = services.runs.get(run)
                done = [i for i, _ in services.runs.metrics(run, ["loss/total"]).get("loss/total", [])]
                if record.state in ("succeeded", "failed", "cancelled"):
                    raise AssertionError(f"run {run} ended ({record.state}) before the viewer saw an iteration: "
                                         f"{losses}\n{workers.logs()}")
                # Seen mid-run: some iterations arrived, and the run is still short of its last.
                return (losses, done) if losses and max(losses) < iterations and max(done, default=0) < iterations \
                    else None

            losses, done = wait_for(seen_while_running, 300, "the viewer to receive iterations mid-run", interval=0.2)
            assert wait_until_final(services, [run], timeout=300) == {run: "succeeded"}, workers.logs()
            wait_for(lambda: iterations_of(chunks_of(download.path).get(str(run), []), "loss/total")[-1:] == [iterations],
                     30, "the last iteration to reach the viewer")
        finally:
            download.stop()
    rows = chunks_of(download.path)[str(run)]
    entities = {e for e, _, _ in rows}
    assert expected_entities(["cam00", "cam01", "cam02", "cam03"], "cross") <= entities, entities
    # The views of the recorded cameras (docs/recordings.md), as the file has them.
    ids, file_entities, _ = read_recording(services, run)
    assert ids == [str(run)] and entities == file_entities
    assert iterations_of(rows, "loss/total") == list(range(10, iterations + 1, 10))
    assert "streaming the recording live to " + proxy_url in workers.log(worker)
    # The proxy stopped with the server.
    log = next(settings.data_dir.parent.glob("serve-*.log")).read_text()
    pid = int(log.split("rerun's gRPC proxy, pid ")[1].split(";")[0])
    wait_for(lambda: not alive(pid), 30, "the live proxy to stop with the server")


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_serve_live_on_a_taken_port_says_so_and_exits(settings):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(RuntimeError, match=rf"(?s)exited 2: .*--live: live proxy: cannot bind 127.0.0.1:{port}"):
            with serve_process(settings, "--workers", "0", "--live", "--live-port", str(port)):
                pass
