"""The command line as tools expect it, each as a real ``crossview`` process (docs/service.md
"Command-line conventions"): ``--version``; exit 2 for a usage error naming the flag, 1 for a
failure (unreachable server, a refusal, a missing file) in one line without a traceback; 130 on
Ctrl-C without a traceback; ``--json`` prints one JSON document and nothing else on stdout; a
progress bar on a terminal and none when stderr is not one."""
from __future__ import annotations

import fcntl
import json
import os
import pty
import signal
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest

from crossview.client import Client
from tests.support import servers

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "CROSSVIEW_TOKEN": ""}


def crossview(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "crossview", *args], capture_output=True, text=True,
                          timeout=timeout, env=ENV)


def last_line(proc: subprocess.CompletedProcess) -> str:
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    return proc.stderr.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def rig_folder(tmp_path_factory):
    from tests.server.rigdata import write_synth_rig

    return write_synth_rig(tmp_path_factory.mktemp("synth") / "rig")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("conventions")
    with servers.serve_process(root / "data", f"sqlite:///{root / 'crossview.db'}", "--workers", "0") as url:
        yield url


def test_version_prints_the_installed_version():
    from crossview.cli import version

    done = crossview("--version")
    assert done.returncode == 0, done.stderr
    assert done.stdout == f"crossview {version()}\n"
    assert version().split(".")[0].isdigit()


@pytest.mark.parametrize("args, flag", [
    (["synth", "--cameras", "0", "--out", "x"], "--cameras"),             # argparse's own check
    (["synth", "--cameras", "1000", "--out", "x"], "--cameras"),          # the command's check
    (["push", "somewhere", "--server", "http://127.0.0.1:9", "--batch", "0"], "--batch"),
    (["push", "somewhere"], "--server"),                                  # a required flag left out
    (["check", "somewhere", "--threshold", "1.5"], "--threshold"),
    (["predict", "ckpt.pt", "--rig", "r", "--out", "o", "--threshold", "2"], "--threshold"),
    (["import", "rig.json", "--images", "i", "--out", "o", "--roi=1,2,3"], "--roi"),
    (["compare", "--server", "http://127.0.0.1:9", "--rig", "r", "--methods", "bogus"], "--methods"),
    (["compare", "--server", "http://127.0.0.1:9", "--rig", "r", "--labeled", "one"], "--labeled"),
    (["runs", "--server", "http://127.0.0.1:9", "--comparison", "0"], "--comparison"),
    (["runs", "--server", "http://127.0.0.1:9", "--state", "done"], "--state"),
    (["pull", "seven", "--server", "http://127.0.0.1:9", "--out", "o"], "run"),
    (["export", "p", "--format", "cvat", "--out", "o.xml", "--name-pattern", "{camera}.png"], "--name-pattern"),
    (["export", "p", "--format", "tiff", "--out", "o"], "--format"),
    (["export", "p", "--format", "cvat", "--out", "o.xml", "--run", "3", "--server", "http://127.0.0.1:9"], "--run"),
    (["suggest", "runs/x", "--count", "101"], "--count"),
    (["suggest", "seven", "--server", "http://127.0.0.1:9"], "run"),
], ids=lambda v: v if isinstance(v, str) else " ".join(v[:2]))
def test_a_usage_error_exits_2_naming_the_flag(args, flag, tmp_path):
    done = subprocess.run([sys.executable, "-m", "crossview", *args], capture_output=True, text=True, timeout=300,
                          env=ENV, cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    line = last_line(done)
    assert line.startswith(f"crossview {args[0]}: error: ") and flag in line, line
    assert done.stdout == "" and list(tmp_path.iterdir()) == []  # nothing was made, nothing was asked


def test_a_failure_exits_1_in_one_line(rig_folder, tmp_path):
    port = servers.free_port()  # nothing listens there
    down = f"http://127.0.0.1:{port}"
    for args, expected in (
            (["push", str(rig_folder), "--server", down, "--name", "r"], f"crossview push: error: create rig 'r': "
                                                                         f"cannot reach {down}: "),
            (["runs", "--server", down], f"crossview runs: error: list runs: cannot reach {down}: "),
            (["pull", "1", "--server", down, "--out", str(tmp_path / "o")], f"crossview pull: error: read run 1: "
                                                                             f"cannot reach {down}: "),
            (["push", str(tmp_path), "--server", down], f"crossview push: error: {tmp_path} has no rig.json"),
            (["predict", str(tmp_path / "none.pt"), "--rig", str(rig_folder), "--out", str(tmp_path / "p")],
             f"crossview predict: error: checkpoint {tmp_path / 'none.pt'} not found"),
            (["export", str(tmp_path / "none"), "--format", "cvat", "--out", str(tmp_path / "o.xml")],
             f"crossview export: error: {tmp_path / 'none'}: no such folder or zip"),
            (["export", str(tmp_path), "--format", "cvat", "--out", str(tmp_path / "o.xml")],
             f"crossview export: error: {tmp_path} has no masks/ folder"),
            (["export", "--run", "1", "--server", down, "--format", "cvat", "--out", str(tmp_path / "o.xml")],
             f"crossview export: error: export run 1's predictions: cannot reach {down}: ")):
        done = crossview(*args)
        assert done.returncode == 1, (args, done.stderr)
        assert last_line(done).startswith(expected), (args, done.stderr)
        assert done.stdout == ""


def test_an_api_refusal_exits_1_with_the_apis_detail(server, rig_folder):
    with Client(server, token="") as cv:
        cv.create_rig("taken")
    done = crossview("push", str(rig_folder), "--server", server, "--name", "taken")
    assert done.returncode == 1
    assert last_line(done) == "crossview push: error: create rig 'taken': the server answered 409: name: a rig " \
                              "named 'taken' exists"


def default_sigint() -> None:
    """In the child before exec: SIGINT back to its default. A shell that starts the suite in the
    background (`./dev test &`, nohup) hands its children SIGINT ignored, and a Python started with
    SIGINT ignored keeps ignoring it (no KeyboardInterrupt): the Ctrl-C under test would never arrive."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def interrupted(proc: subprocess.Popen, started) -> tuple[str, str]:
    """SIGINT to ``proc`` once ``started()`` holds (it running the long part); its output."""
    deadline = time.monotonic() + 240
    while not started():
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    return proc.communicate(timeout=120)


def test_ctrl_c_exits_130_without_a_traceback_and_leaves_nothing_half_written(tmp_path):
    out = tmp_path / "big"
    proc = subprocess.Popen([sys.executable, "-m", "crossview", "synth", "--cameras", "8", "--frames", "5000",
                             "--size", "64x48", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=ENV, preexec_fn=default_sigint)
    lines = []
    stdout, stderr = interrupted(proc, lambda: lines.append(proc.stdout.readline()) or "frame 2/" in lines[-1])
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr
    assert stderr.strip().splitlines()[-1] == "crossview: interrupted"
    assert not out.exists() and list(tmp_path.iterdir()) == []  # synth writes a staged folder, renamed at the end


def test_ctrl_c_while_following_a_comparison_exits_130(server, rig_folder):
    with Client(server, token="") as cv:
        rig = cv.push(rig_folder, "interrupted")
    proc = subprocess.Popen([sys.executable, "-m", "crossview", "compare", "--server", server, "--rig", str(rig.id),
                             "--methods", "no_aug", "--labeled", "1", "--iterations", "5", "--wait", "--poll", "0.2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
                            preexec_fn=default_sigint)
    first = []
    stdout, stderr = interrupted(proc, lambda: first.append(proc.stdout.readline()) or first[-1].strip().isdigit())
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and stderr.strip().splitlines()[-1] == "crossview: interrupted"
    with Client(server, token="") as cv:  # the comparison stays queued on the server
        assert cv.comparison(int(first[-1])).states == {"queued": 1}


def test_json_prints_one_document_and_nothing_else_on_stdout(server, rig_folder, tmp_path):
    pushed = crossview("push", str(rig_folder), "--server", server, "--name", "json-rig", "--json")
    assert pushed.returncode == 0, pushed.stderr
    rig = json.loads(pushed.stdout)  # the whole of stdout is the document
    assert (rig["name"], rig["images"], rig["masks"]) == ("json-rig", 8, 8)

    submitted = crossview("compare", "--server", server, "--rig", "json-rig", "--methods", "no_aug,cross",
                          "--labeled", "1", "--iterations", "5", "--json")
    assert submitted.returncode == 0, submitted.stderr
    document = json.loads(submitted.stdout)
    assert document["results"] is None and document["comparison"]["rig_id"] == rig["id"]
    runs = [r["id"] for r in document["comparison"]["runs"]]

    listed = crossview("runs", "--server", server, "--comparison", str(document["comparison"]["id"]), "--json")
    assert listed.returncode == 0, listed.stderr
    assert [r["id"] for r in json.loads(listed.stdout)["runs"]] == runs
    table = crossview("runs", "--server", server, "--comparison", str(document["comparison"]["id"]))
    assert table.stdout.splitlines()[0].split() == ["run", "comparison", "method", "L", "state", "attempt",
                                                    "iteration", "loss", "iou", "worker"]
    assert [line.split()[0] for line in table.stdout.splitlines()[1:]] == [str(r) for r in runs]

    pulled = crossview("pull", str(runs[0]), "--server", server, "--out", str(tmp_path / "run"), "--json")
    assert pulled.returncode == 0, pulled.stderr
    answer = json.loads(pulled.stdout)
    assert (answer["run"], answer["state"], answer["folder"]) == (runs[0], "queued", str(tmp_path / "run"))
    assert sorted(answer["missing"]) == ["checkpoint", "predictions", "recording"]
    assert all(Path(p).is_file() for p in answer["files"].values())

    checked = crossview("check", str(rig_folder), "--method", "direct", "--json")
    assert checked.returncode in (0, 1), checked.stderr
    report = json.loads(checked.stdout)
    assert report["passed"] is (checked.returncode == 0) and len(report["views"]) == 4
    assert "cover" in checked.stderr  # the table went to stderr


def test_export_json_names_the_file_and_its_views(rig_folder, tmp_path):
    from crossview.masks.cvat import read_cvat

    done = crossview("export", str(rig_folder), "--format", "cvat", "--out", str(tmp_path / "masks.xml"),
                     "--category", "monkey", "--name-pattern", "{camera}/frame_{frame}.PNG", "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == {"format": "cvat", "out": str(tmp_path / "masks.xml"),
                                       "bytes": (tmp_path / "masks.xml").stat().st_size, "views": 8, "annotated": 8}
    images = read_cvat((tmp_path / "masks.xml").read_bytes(), "masks.xml", max_pixels=1 << 20,
                       max_parse_bytes=1 << 24)
    assert [i.source for i in images][:2] == ["cam00/frame_000000.PNG", "cam00/frame_000001.PNG"]
    assert list(tmp_path.iterdir()) == [tmp_path / "masks.xml"]  # no temporary left beside it


def run_on_a_terminal(args: list[str], cwd: Path) -> tuple[int, bytes]:
    """``crossview ARGS`` with stderr on a pseudo-terminal of 100 columns; its status and stderr."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    proc = subprocess.Popen([sys.executable, "-m", "crossview", *args], stdout=subprocess.DEVNULL, stderr=slave,
                            env=ENV, cwd=cwd)
    os.close(slave)
    seen = b""
    while True:
        try:
            chunk = os.read(master, 1 << 16)
        except OSError:  # the process closed its end
            break
        if not chunk:
            break
        seen += chunk
    os.close(master)
    return proc.wait(timeout=300), seen


def test_a_progress_bar_on_a_terminal_and_none_off_it(rig_folder, tmp_path):
    args = [str(rig_folder / "rig.json"), "--images", str(rig_folder / "images"), "--masks", str(rig_folder / "masks")]
    status, terminal = run_on_a_terminal(["import", *args, "--out", str(tmp_path / "on-tty")], tmp_path)
    assert status == 0, terminal[-2000:]
    assert b"\rimport: 100%|" in terminal and b"| 4/4 " in terminal
    piped = crossview("import", *args, "--out", str(tmp_path / "piped"))
    assert piped.returncode == 0, piped.stderr
    assert "\r" not in piped.stderr and "%|" not in piped.stderr and piped.stderr.strip() == ""
    assert piped.stdout == f"wrote {tmp_path / 'piped'}\n"


def test_predict_draws_no_bar_when_stderr_is_not_a_terminal(rig_folder, tmp_path, capfd):
    import torch

    from crossview.model import build_model
    from crossview.predict import predict_rig
    from crossview.train.checkpoint import load_checkpoint, save_checkpoint

    model = build_model("deeplab", "tiny")
    path = save_checkpoint(tmp_path / "ckpt.pt", model=model, optimizer=torch.optim.SGD(model.parameters(), 0.1),
                           spec={"input_size": 32, "crop_margin": 0.1}, iteration=1)
    capfd.readouterr()
    predict_rig(load_checkpoint(path), rig_folder, tmp_path / "out")
    assert "\r" not in capfd.readouterr().err
    assert len(list((tmp_path / "out" / "masks").rglob("*.png"))) == 8


def test_trainings_bar_is_drawn_on_a_terminal_only(capfd, monkeypatch):
    from crossview.train.offline import _Progress

    off = _Progress(10, "train", enabled=True)  # stderr is pytest's capture, not a terminal
    off(5, 10, {"loss/total": 0.5})
    off.close()
    assert off.bar is None and capfd.readouterr().err == ""
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    on = _Progress(10, "train", enabled=True)
    on(5, 10, {"loss/total": 0.5})
    on.close()
    assert "train:  50%" in capfd.readouterr().err
