"""What the wheel and the image are built from, checked without building them (fast):
pyproject.toml's package list, the Dockerfile's steps, the checkout's import mapping and the
extras' error (docs/architecture.md "Packaging", docs/service.md "Installing")."""
from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

from tests.deploy.dockerfile import (ROOT, arg_default, copied_sources, instructions, pyproject, stage_chain,
                                     wheel_sources)

CODE_FOLDERS = {"crossview", "server", "worker", "migrations", "web"}


def test_pyproject_lists_every_package_folder_under_its_installed_name():
    tool = pyproject()["tool"]["setuptools"]
    folders = {"crossview": "crossview", **{folder: name for name, folder in tool["package-dir"].items()}}
    assert set(folders) == CODE_FOLDERS  # server/, worker/, migrations/ and web/ install inside crossview
    expected = set()
    for folder, name in folders.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            expected.add(".".join([name, *init.parent.relative_to(ROOT / folder).parts]))
    expected.add("crossview.web")  # the UI: data only
    assert set(tool["packages"]) == expected
    assert all(name == "crossview" or name.startswith("crossview.") for name in tool["packages"])


def test_the_dockerfile_copies_what_the_wheel_needs_and_installs_dependencies_first():
    steps = instructions()
    server = [s for s in steps if s.keyword == "FROM"][-1].stage
    assert server == "server"  # the default target is the server
    chain = stage_chain(steps, server)
    assert wheel_sources() <= set(copied_sources(chain)), "the Dockerfile copies every folder the wheel needs"
    assert CODE_FOLDERS <= set(copied_sources(chain))

    def index(predicate) -> int:
        return next(i for i, s in enumerate(chain) if predicate(s))

    def runs(fragment: str):
        return lambda s: s.keyword == "RUN" and fragment in s.text

    first_code = index(lambda s: s.keyword == "COPY" and set(copied_sources([s])) & CODE_FOLDERS)
    last_code = max(i for i, s in enumerate(chain) if s.keyword == "COPY" and set(copied_sources([s])) & CODE_FOLDERS)
    copy_pyproject = index(lambda s: s.keyword == "COPY" and copied_sources([s]) == ["pyproject.toml"])
    torch = index(runs('"torch==${TORCH_VERSION}"'))
    requirements = index(runs("pip install -r"))
    install = index(runs("pip install --no-deps ."))
    # torch before everything that changes; the other dependencies from pyproject.toml alone; the
    # code last, as a wheel without dependencies (a code change reinstalls neither).
    assert torch < copy_pyproject < requirements < first_code <= last_code < install
    assert "-e" not in shlex.split(chain[install].text)


def test_the_dockerfile_torch_is_the_pinned_one():
    steps = instructions()
    pins = [d for d in pyproject()["project"]["dependencies"] if re.match(r"torch\b", d)]
    assert pins == [f"torch=={arg_default(steps, 'TORCH_VERSION')}"]
    assert arg_default(steps, "TORCH_INDEX") == "https://download.pytorch.org/whl/cpu"


def test_the_dockerfile_requirements_step_lists_the_base_and_its_extras(tmp_path):
    """The RUN step that reads pyproject.toml, run here on this pyproject.toml."""
    steps = instructions()
    step = next(s for s in steps if s.keyword == "RUN" and "tomllib" in s.text)
    argv = shlex.split(step.text.partition(" > ")[0])
    assert argv[:2] == ["python", "-c"]
    extras = arg_default(steps, "EXTRAS")
    assert extras == "server,postgres"
    shutil.copy(ROOT / "pyproject.toml", tmp_path)

    def listed(extras: str) -> list[str]:
        out = subprocess.run([sys.executable, "-c", argv[2], extras], cwd=tmp_path, capture_output=True,
                             text=True, check=True, timeout=60)
        return out.stdout.split()

    project = pyproject()["project"]
    optional = project["optional-dependencies"]
    assert listed(extras) == project["dependencies"] + [d for d in optional["server"] + optional["postgres"]
                                                         if not d.startswith("crossview")]
    assert {"fastapi>=0.115", "psycopg[binary]>=3.1"} <= set(listed(extras))
    assert listed("") == project["dependencies"]  # a worker-only image: no web stack
    assert not {d for d in listed("") if re.match(r"(fastapi|uvicorn|sqlalchemy|alembic)\b", d)}


def test_the_server_image_is_healthy_on_api_health():
    steps = instructions()
    server = [s for s in steps if s.stage == "server"]
    health = [s for s in server if s.keyword == "HEALTHCHECK"]
    assert len(health) == 1 and "http://127.0.0.1:8000/api/health" in health[0].text
    cmd = [s for s in server if s.keyword == "CMD"][-1].text
    assert '"serve"' in cmd and '"8000"' in cmd
    worker = [s for s in steps if s.stage == "worker"]
    assert [s.text for s in worker if s.keyword == "HEALTHCHECK"] == []


def test_the_extras_bring_the_server_stack_and_test_installs_everything():
    optional = pyproject()["project"]["optional-dependencies"]
    base = " ".join(pyproject()["project"]["dependencies"])
    for name in ("fastapi", "uvicorn", "sqlalchemy", "alembic", "python-multipart", "psycopg"):
        assert name not in base  # a worker machine installs no web or database stack
    assert any(d.startswith("fastapi") for d in optional["server"])
    assert any(d.startswith("psycopg") for d in optional["postgres"])
    assert "crossview[server,postgres]" in optional["test"]  # ./dev setup's `pip install -e '.[test]'`


def write_checkout(root: Path, marker: str) -> Path:
    """A checkout's shape: this crossview/__init__.py, pyproject.toml and the three folders."""
    (root / "crossview").mkdir(parents=True)
    shutil.copy(ROOT / "crossview" / "__init__.py", root / "crossview" / "__init__.py")
    (root / "pyproject.toml").write_text("")
    for folder in ("server", "worker", "migrations", "tests"):
        (root / folder / "sub").mkdir(parents=True)
        (root / folder / "__init__.py").write_text(f"WHERE = {marker!r}\n")
        (root / folder / "sub" / "__init__.py").write_text("")
    return root


def test_a_checkout_imports_its_own_server_worker_and_migrations(tmp_path):
    """A worktree on PYTHONPATH imports its own server/, also when another checkout is installed
    editable (setuptools' editable finder, which sits after the path finders, would map
    crossview.server to that checkout's folder): the crossview imported decides."""
    mine, other = write_checkout(tmp_path / "worktree", "mine"), write_checkout(tmp_path / "main", "other")
    editable = (
        "import importlib.util, sys\n"
        "class Editable:\n"  # what `pip install -e` of the other checkout installs, reduced
        "    def find_spec(self, name, path=None, target=None):\n"
        f"        for package in ('crossview.server', 'crossview.worker', 'crossview.migrations'):\n"
        "            if name == package:\n"
        f"                folder = {str(other)!r} + '/' + package.split('.')[1]\n"
        "                return importlib.util.spec_from_file_location(name, folder + '/__init__.py',"
        " submodule_search_locations=[folder])\n"
        "sys.meta_path.append(Editable())\n")
    code = editable + (
        "import crossview.server, crossview.worker, crossview.migrations, crossview.server.sub\n"
        "print(crossview.__file__, crossview.server.WHERE, crossview.worker.WHERE, crossview.migrations.WHERE,"
        " crossview.server.sub.__file__)\n"
        "import importlib.util\n"
        "print(importlib.util.find_spec('crossview.tests'), importlib.util.find_spec('crossview.server.nothing'))\n")
    env = {**os.environ, "PYTHONPATH": str(mine)}
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    first, second = out.stdout.splitlines()
    assert first.split() == [str(mine / "crossview" / "__init__.py"), "mine", "mine", "mine",
                             str(mine / "server" / "sub" / "__init__.py")]
    assert second == "None None"  # only the three names are mapped, not the checkout's other folders


def test_this_checkout_imports_its_own_folders():
    out = subprocess.run([sys.executable, "-c", "import crossview.server, crossview.worker, crossview.migrations; "
                          "print(crossview.server.__file__, crossview.worker.__file__, crossview.migrations.__file__)"],
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [str(ROOT / f / "__init__.py") for f in ("server", "worker", "migrations")]


def test_serve_without_the_server_extra_names_the_extra(tmp_path):
    """A worker-only install (no FastAPI): `crossview serve` says which extra to install."""
    code = ("import sys\nsys.modules['fastapi'] = None  # as if not installed\n"
            "from crossview.cli import main\nsys.exit(main(sys.argv[1:]))\n")
    out = subprocess.run([sys.executable, "-c", code, "serve", "--data-dir", str(tmp_path / "data")], cwd=tmp_path,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines()[-1] == ("crossview serve: error: fastapi is not installed; it comes with "
                                                  "crossview's server extra: pip install 'crossview[server]'")
    assert not (tmp_path / "data" / "crossview.db").exists()
