"""A spec's file paths (``init``, ``backbone_weights``) are read by a worker only under the folders
its operator allowed (``crossview worker --weights-dir DIR``, ``CROSSVIEW_WORKER_WEIGHTS_DIRS``;
docs/security/worker-files.md). Anyone who may launch runs writes the spec; without this rule a
spec made any worker open (or probe) any path on its own machine.

- No folder allowed (the default): a run whose spec names a file fails before anything is read,
  its error naming the field and the flag that allows a folder; ``init: run:ID`` stays allowed.
- Folders allowed: a path is resolved (``..``, symlinks) before the check; ``/etc/passwd``, a
  ``../`` out of the folder and a symlink inside it that points out are refused the same way,
  whether or not the file exists (no oracle), and the error does not say where a symlink points.
- A checkpoint inside an allowed folder is read: the run trains from it.

A real uvicorn (the ``api`` fixture) and real ``crossview worker`` processes; the store is read
after each run: state, error, no metrics and no checkpoint for a refused run.
"""
from __future__ import annotations

import os

import pytest
import torch

from crossview.model import build_model
from crossview.train.checkpoint import load_checkpoint, save_checkpoint
from tests.server.rigdata import loaded_rig
from tests.worker.service import WorkerProcesses, queue_runs, store_of, wait_until_final

SQLITE = pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)  # one backend: the rule is the worker's


@pytest.fixture
def workers(tmp_path):
    pool = WorkerProcesses(tmp_path / "workers")
    try:
        yield pool
    finally:
        pool.stop_all()


def refused(api, run: int) -> str:
    """The error of a run refused before it trained: failed, nothing of training stored."""
    got = api.services.runs.get(run)
    assert got.state == "failed", (run, got.state, got.error)
    store = store_of(api.services)
    assert store.latest_checkpoint(run) is None
    assert not api.services.runs.metrics(run)
    error = got.error or ""
    # Raised by the worker's check, before the loop and before any load.
    assert "warm_start.py" not in error and "torch.load" not in error and "load_checkpoint" not in error, error
    return error


@SQLITE
def test_a_worker_without_weights_folders_reads_no_spec_file(api, synth_folder, workers, tmp_path):
    rig = loaded_rig(api, synth_folder)
    backbone = {"model": "deeplabv3_resnet18", "preset": "small", "backbone_weights": "/etc/passwd"}
    passwd, missing, weights, from_run = (
        queue(api, rig, fields) for fields in ({"init": "/etc/passwd"}, {"init": "/no/such/file.pt"}, backbone,
                                               {"init": f"run:{10**6}"}))
    workers.start(api.server.url, "--exit-when-idle", "2", "--no-warm-up")
    assert wait_until_final(api.services, [passwd, missing, weights, from_run], timeout=300) == \
        {passwd: "failed", missing: "failed", weights: "failed", from_run: "failed"}, workers.logs()

    for run, field, path in ((passwd, "init", "/etc/passwd"), (missing, "init", "/no/such/file.pt"),
                             (weights, "backbone_weights", "/etc/passwd")):
        error = refused(api, run)
        assert (f"SpecError: spec field '{field}': {path!r}: this worker reads no spec files; its operator "
                "allows a folder with `crossview worker --weights-dir DIR` (or CROSSVIEW_WORKER_WEIGHTS_DIRS)") \
            in error, error
    # No oracle: an existing file and a missing one are refused alike.
    assert _message(refused(api, passwd)).replace("/etc/passwd", "P") == \
        _message(refused(api, missing)).replace("/no/such/file.pt", "P")
    # run:ID is no file: the worker asks the server, which says that run does not exist.
    error = api.services.runs.get(from_run).error or ""
    assert "SpecError: spec field 'init'" in error and "--weights-dir" not in error, error


@SQLITE
def test_paths_out_of_the_allowed_folders_are_refused_and_one_inside_is_read(api, synth_folder, workers, tmp_path):
    rig = loaded_rig(api, synth_folder)
    allowed, outside = tmp_path / "weights", tmp_path / "outside"
    allowed.mkdir()
    outside.mkdir()
    inside = allowed / "start.pt"
    torch.manual_seed(0)
    model = build_model("deeplab", preset="tiny")
    save_checkpoint(inside, model=model, optimizer=torch.optim.Adam(model.parameters()), spec={"name": "made"},
                    iteration=7)
    secret = outside / "secret.pt"
    secret.write_bytes(inside.read_bytes())  # a good checkpoint: refused for where it is, not what it holds
    (allowed / "link.pt").symlink_to(secret)
    (allowed / "dir").symlink_to(outside, target_is_directory=True)
    hostile = {
        "/etc/passwd": "/etc/passwd",
        "dotdot": f"{allowed}/../outside/secret.pt",
        "link": str(allowed / "link.pt"),
        "linked-dir": str(allowed / "dir" / "secret.pt"),
        "prefix": f"{allowed}-not/secret.pt",  # a sibling whose name starts with the folder's
    }
    bad = {key: queue(api, rig, {"init": path}) for key, path in hostile.items()}
    good = queue(api, rig, {"init": f"{allowed}/sub/../start.pt"})
    (allowed / "sub").mkdir()
    runs = [*bad.values(), good]
    workers.start(api.server.url, "--exit-when-idle", "2", "--no-warm-up", "--weights-dir", str(allowed),
                  "--weights-dir", str(tmp_path / "workers"))
    states = wait_until_final(api.services, runs, timeout=400)
    assert states == {**{r: "failed" for r in bad.values()}, good: "succeeded"}, workers.logs()

    for key, run in bad.items():
        error = refused(api, run)
        assert (f"SpecError: spec field 'init': {hostile[key]!r} is outside the folders this worker reads spec "
                "files from (its operator allows one with `crossview worker --weights-dir DIR`)") in error, error
        assert str(secret) not in error.replace(hostile[key], ""), error  # where a symlink points is not said

    store = store_of(api.services)
    log = store.log_tail(good)
    assert f"init: model weights of {allowed / 'start.pt'} (iteration 7)" in log, log
    (tmp_path / "after.pt").write_bytes(api.services.blobs.read_bytes(store.latest_checkpoint(good).sha256))
    after = load_checkpoint(tmp_path / "after.pt")["model"]["state"]["stem.0.weight"]
    before = model.state_dict()["stem.0.weight"]
    assert (after - before).abs().max() < 0.05 * before.abs().max() and not torch.equal(after, before)


def queue(api, rig: dict, fields: dict) -> int:
    """One queued run of 1 iteration whose spec holds ``fields``, as a user's launch stores it."""
    return queue_runs(api.services, rig, [("no_aug", ["cam00", "cam01"])], spec={"iterations": 1, **fields})[0]


def _message(error: str) -> str:
    """The exception's line of a traceback's tail."""
    return next(line for line in error.splitlines() if line.startswith("crossview.train.spec"))


def test_the_cli_refuses_a_weights_folder_that_is_not_one(tmp_path, capsys):
    from crossview.cli import main
    from tests.support.servers import free_port

    # A dead port: the error comes before any request.
    assert main(["worker", "--server", f"http://127.0.0.1:{free_port()}", "--weights-dir", str(tmp_path / "none")]) == 2
    assert f"--weights-dir {tmp_path / 'none'}: not a folder" in capsys.readouterr().err


def test_the_environment_variable_lists_folders_and_a_flag_replaces_it(tmp_path, monkeypatch):
    import argparse

    from crossview.worker.cli import add_arguments, weights_dirs

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    monkeypatch.setenv("CROSSVIEW_WORKER_WEIGHTS_DIRS", os.pathsep.join(["/a", "/b"]))
    assert weights_dirs(parser.parse_args([])) == ["/a", "/b"]
    assert weights_dirs(parser.parse_args(["--weights-dir", "/c", "--weights-dir", "/d"])) == ["/c", "/d"]
    monkeypatch.delenv("CROSSVIEW_WORKER_WEIGHTS_DIRS")
    assert weights_dirs(parser.parse_args([])) == []


def test_a_path_outside_as_text_is_refused_without_touching_the_file_system(tmp_path, monkeypatch):
    from crossview.train.spec import SpecError
    from crossview.worker.spec_files import allowed_path, resolve_folders

    folders = resolve_folders([tmp_path])
    touched: list[str] = []

    def no_stat(path, *args, **kwargs):
        touched.append(str(path))
        raise AssertionError(f"stat of {path}")

    monkeypatch.setattr(os, "stat", no_stat)
    monkeypatch.setattr(os, "lstat", no_stat)
    for value in ("/etc/passwd", f"{tmp_path}/../x.pt", f"{tmp_path}x/y.pt"):
        with pytest.raises(SpecError) as caught:
            allowed_path("init", value, folders)
        assert caught.value.fields == ["init"] and "is outside the folders" in str(caught.value)
    with pytest.raises(SpecError, match="this worker reads no spec files"):
        allowed_path("backbone_weights", "/etc/passwd", ())
    assert touched == []
