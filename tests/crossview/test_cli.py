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
                                                    "export", "suggest", "serve", "token", "push", "pull", "runs",
                                                    "worker"]


def test_python_dash_m_reports_errors_like_the_console_script(tmp_path):
    # A subcommand's error path through `python -m crossview`: same prefix, same exit status 2.
    proc = subprocess.run([sys.executable, "-m", "crossview", "check", str(tmp_path / "missing")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith("crossview check: error: ")


def help_text(capsys, *args: str) -> str:
    """A subcommand's ``--help``, built in this process, its lines joined (argparse wraps them)."""
    from crossview.cli import main

    with pytest.raises(SystemExit) as exit_:
        main([*args, "--help"])
    assert exit_.value.code == 0
    return " ".join(capsys.readouterr().out.split())


def help_defaults(text: str, flags) -> dict[str, str]:
    """Each flag's ``(default X)`` in a help text's list of options (the usage line left out)."""
    options = text.split(" options: ", 1)[1]
    return {flag: re.search(re.escape(flag) + r" \S+ .*?\(default (\S+?)\)", options).group(1) for flag in flags}


@pytest.mark.parametrize("command", ["train", "compare"])
def test_the_override_flags_show_the_spec_defaults_read_from_experiment_spec(command, capsys, monkeypatch):
    from crossview.commands.train import OVERRIDES
    from crossview.train.spec import ExperimentSpec

    flags = {flag: field for flag, field, _, _ in OVERRIDES}
    if command == "compare":
        flags["--tolerance"] = "tolerance_px"
    text = help_text(capsys, command)
    assert help_defaults(text, flags) == {flag: str(ExperimentSpec.model_fields[f].default) for flag, f in flags.items()}
    assert "--preset PRESET model preset (tiny, small, paper)" in text
    # Read when the help is printed, not typed in the command: another default shows at once.
    monkeypatch.setattr(ExperimentSpec.model_fields["iterations"], "default", 1234)
    assert help_defaults(help_text(capsys, command), ["--iterations"]) == {"--iterations": "1234"}


def test_a_preset_outside_the_specs_choices_is_refused_by_the_parser(tmp_path, capsys):
    from crossview.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["train", str(tmp_path / "spec.yaml"), "--out", str(tmp_path / "run"), "--preset", "huge"])
    assert exit_.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "crossview train: error: argument --preset: invalid choice: 'huge' (choose from 'tiny', 'small', 'paper')")
