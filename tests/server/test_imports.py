"""docs/architecture.md's import rules ("The pieces") for server/: never crossview's training; CLI modules stay light."""
from __future__ import annotations

import json
import subprocess
import sys


def modules_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", f"{code}\nimport sys, json; print(json.dumps(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True, timeout=300)
    return set(json.loads(out.stdout.splitlines()[-1]))


def test_the_server_never_imports_the_training_loop_or_rerun():
    loaded = modules_after("import crossview.server.api.app, crossview.server.services.check_runner, crossview.server.services.ingest; crossview.server.api.app.create_app()")
    assert not {m for m in loaded if m.startswith(("crossview.train", "crossview.model", "rerun"))}


def test_the_subcommand_modules_import_no_web_or_database_stack():
    loaded = modules_after("import crossview.server.cli.serve, crossview.server.cli.token")
    assert not {m for m in loaded if m.split(".")[0] in ("fastapi", "uvicorn", "sqlalchemy", "alembic", "starlette")}
