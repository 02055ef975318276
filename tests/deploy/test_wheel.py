"""An installed crossview is a whole crossview (issue 21): the wheel, built from what the
Dockerfile copies, installed (not editable) into a fresh virtual environment outside the checkout,
serves its UI and trains a comparison with its own `crossview worker`, from an empty folder and
without the checkout on any path. docker does not run here; these are the Dockerfile's steps."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import httpx
import pytest

from tests.deploy.dockerfile import ROOT, copied_sources, instructions, stage_chain
from tests.support.servers import free_port, stop_processes, wait_until_healthy
from tests.worker.service import TINY, wait_for

pytestmark = pytest.mark.slow


def clean_environment(**extra: str) -> dict:
    """This process's environment without what points at the checkout or at the suite's settings."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME") and not k.startswith("CROSSVIEW_")}
    return {**env, "PYTHONNOUSERSITE": "1", **extra}


def run(argv, cwd: Path, env: dict, timeout: float = 300) -> subprocess.CompletedProcess:
    done = subprocess.run([str(a) for a in argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{argv}: {done.stdout[-2000:]}\n{done.stderr[-4000:]}"
    return done


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The wheel built from a copy of the Dockerfile's COPY sources alone, installed with the
    server extra into a new venv; returns the venv's bin folder."""
    tmp = tmp_path_factory.mktemp("wheel")
    source = tmp / "source"
    source.mkdir()
    for name in copied_sources(stage_chain(instructions(), "server")):
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, source / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(ROOT / name, source / name)
    env = clean_environment()
    # setuptools from this environment: the build needs nothing from the network.
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", tmp / "dist", source],
        tmp, env)
    (wheel,) = (tmp / "dist").glob("crossview-*.whl")
    venv.EnvBuilder(with_pip=True).create(tmp / "venv")
    bindir = tmp / "venv" / "bin"
    # torch==2.13.0 as pyproject pins it (a local wheel here), the rest from the package index.
    run([bindir / "python", "-m", "pip", "install", "-q", "--no-compile", f"{wheel}[server]"], tmp, env, timeout=900)
    return bindir


def test_the_wheel_installs_nothing_top_level_but_crossview(installed):
    (wheel,) = (installed.parent.parent / "dist").glob("crossview-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = archive.namelist()
        top_level = archive.read(next(n for n in names if n.endswith(".dist-info/top_level.txt"))).decode().split()
    assert {n.split("/")[0] for n in names} == {"crossview", "crossview-0.1.0.dist-info"}
    assert top_level == ["crossview"]
    # The UI, the migrations and every module of the folders are in the package.
    for folder, package in (("web", "crossview/web"), ("migrations", "crossview/migrations"),
                            ("server", "crossview/server"), ("worker", "crossview/worker")):
        files = {f"{package}/{p.relative_to(ROOT / folder).as_posix()}" for p in (ROOT / folder).rglob("*")
                 if p.is_file() and "__pycache__" not in p.parts}
        assert files <= set(names), sorted(files - set(names))


def test_the_installed_crossview_serves_its_ui_and_trains_with_its_worker(installed, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    env = clean_environment()
    crossview = installed / "crossview"
    where = run([installed / "python", "-c", "import crossview, crossview.server, crossview.worker, "
                 "crossview.migrations, importlib.util; print(crossview.server.__file__); "
                 "print([importlib.util.find_spec(n) for n in ('server', 'worker', 'migrations')])"], empty, env)
    site = installed.parent / "lib"
    assert where.stdout.splitlines()[0].startswith(str(site)) and "/crossview/server/" in where.stdout
    assert where.stdout.splitlines()[1] == "[None, None, None]"

    user = run([crossview, "token", "create", "alice", "--role", "user"], empty, env).stdout.strip()
    worker_token = run([crossview, "token", "create", "box", "--role", "worker"], empty, env).stdout.strip()
    (tmp_path / "worker-token").write_text(worker_token)
    rig_folder = tmp_path / "rig"
    run([crossview, "synth", "--rig", "dome", "--cameras", "4", "--frames", "2", "--size", "64x48", "--seed", "0",
         "--out", rig_folder], empty, env)

    port = free_port()
    url = f"http://127.0.0.1:{port}"
    log = tmp_path / "serve.log"
    procs = []
    try:
        with open(log, "wb") as out:
            procs.append(subprocess.Popen([crossview, "serve", "--port", str(port), "--workers", "0"], cwd=empty,
                                          env=env, stdout=out, stderr=subprocess.STDOUT))
        wait_until_healthy(url, procs[0], 120, logs=lambda: log.read_text(errors="replace")[-3000:])
        assert (empty / "crossview-data" / "crossview.db").is_file()  # the default data folder, migrated

        page = httpx.get(f"{url}/", timeout=30)
        assert page.status_code == 200 and "text/html" in page.headers["content-type"]
        scripts = re.findall(r'<script[^>]+src="(/static/[^"]+\.js)"', page.text)
        assert scripts
        script = httpx.get(f"{url}{scripts[0]}", timeout=30)
        assert script.status_code == 200 and "javascript" in script.headers["content-type"]
        assert script.content == (ROOT / "web" / scripts[0].lstrip("/")).read_bytes()

        pushed = run([crossview, "push", rig_folder, "--server", url, "--token", user, "--quiet"], empty, env)
        rig = int(pushed.stdout.split()[-1])
        auth = {"Authorization": f"Bearer {user}"}
        base = {k: v for k, v in TINY.items() if k not in ("name", "rig")}
        reply = httpx.post(f"{url}/api/comparisons", headers=auth, timeout=60, json={
            "rig": str(rig), "base_spec": base, "methods": ["no_aug", "cross"], "labeled": [2]})
        assert reply.status_code == 201, reply.text
        comparison = reply.json()["id"]

        worker_log = tmp_path / "worker.log"
        with open(worker_log, "wb") as out:
            procs.append(subprocess.Popen([crossview, "worker", "--server", url, "--token-file", tmp_path / "worker-token",
                                           "--cache-dir", tmp_path / "cache", "--no-warm-up"], cwd=empty, env=env,
                                          stdout=out, stderr=subprocess.STDOUT))

        def done():
            assert procs[1].poll() is None, worker_log.read_text()[-3000:]
            results = httpx.get(f"{url}/api/comparisons/{comparison}/results", headers=auth, timeout=30).json()
            return results if results["complete"] else None
        results = wait_for(done, 300, "the comparison to finish", interval=0.5)
        assert [row["method"] for row in results["rows"]] == ["no_aug", "cross"]
        assert all(v is not None for row in results["rows"] for v in row["iou"])
    finally:
        stop_processes(reversed(procs), timeout=60)
