"""The command line's entry points, and that asking for help loads none of the heavy modules."""
from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

from crossview.cli import SUBCOMMANDS

# What the work needs and the parser must not load: each costs from a tenth of a second (numpy)
# to seconds (torch) before a single line of help appears.
HEAVY = ("torch", "numpy", "numba", "cv2", "rerun", "matplotlib", "pydantic", "crossview.geometry",
         "crossview.train.loop")


def imported_modules(*args: str) -> tuple[subprocess.CompletedProcess, set[str]]:
    """Run ``python -m crossview ARGS`` in a fresh interpreter; its result and every module it
    had loaded when it exited (sys.modules: also what importlib loaded, which -X importtime omits)."""
    script = ("import json, runpy, sys\n"
              f"sys.argv = ['crossview', *{list(args)!r}]\n"
              "try:\n"
              "    runpy.run_module('crossview', run_name='__main__', alter_sys=True)\n"
              "except SystemExit as exc:\n"
              "    status = exc.code\n"
              "sys.stderr.write('\\nMODULES ' + json.dumps(sorted(sys.modules)))\n"
              "sys.exit(status)\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    names = set(json.loads(proc.stderr.rsplit("MODULES ", 1)[1]))
    return proc, names


@pytest.mark.parametrize("args", [("--help",), ("check", "--help")], ids=["crossview", "check"])
def test_help_builds_every_subcommand_and_imports_no_heavy_module(args):
    proc, names = imported_modules(*args)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.startswith("usage: crossview"), proc.stdout[:200]
    # The full parser was built: every subcommand's module was imported and registered.
    assert {module.__name__ for _, module, _ in SUBCOMMANDS} <= names
    assert "torch" not in names
    loaded = sorted(h for h in HEAVY if h in names or any(n.startswith(h + ".") for n in names))
    assert loaded == [], f"`crossview {' '.join(args)}` imported {loaded}"


def test_top_help_lists_every_subcommand():
    proc, _ = imported_modules("--help")
    listed = re.findall(r"^    (\w+)\s", proc.stdout, flags=re.MULTILINE)
    assert listed == [name for name, _, _ in SUBCOMMANDS]
    assert [name for name, _, _ in SUBCOMMANDS] == ["synth", "import", "check", "train", "compare", "predict",
                                                    "serve", "token", "push", "pull", "worker"]


def test_python_dash_m_reports_errors_like_the_console_script(tmp_path):
    # A subcommand's error path through `python -m crossview`: same prefix, same exit status 2.
    proc = subprocess.run([sys.executable, "-m", "crossview", "check", str(tmp_path / "missing")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith("crossview check: error: ")
