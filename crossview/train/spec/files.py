"""A spec as a file: :func:`load_spec` and :func:`save_spec`, JSON or YAML by the file's suffix."""
from __future__ import annotations

import json
from pathlib import Path

import yaml

from crossview.train.spec.errors import SpecError
from crossview.train.spec.model import ExperimentSpec, spec_from_dict


def _unknown_suffix(path: Path, suffix: str) -> SpecError:
    return SpecError(f"spec file {path}: unknown suffix {suffix!r} (use .json, .yaml or .yml)")


def load_spec(path: str | Path) -> ExperimentSpec:
    """Read a spec from ``.json``, ``.yaml`` or ``.yml`` (by suffix)."""
    path = Path(path)
    text = path.read_text()  # FileNotFoundError propagates as itself.
    suffix = path.suffix.lower()
    try:
        if suffix == ".json":
            data = json.loads(text)
        elif suffix in (".yaml", ".yml"):
            data = yaml.safe_load(text)
        else:
            raise _unknown_suffix(path, suffix)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise SpecError(f"spec file {path}: cannot parse: {exc}") from None
    try:
        return spec_from_dict(data)
    except SpecError as exc:
        raise SpecError(f"{path}: {exc}", exc.fields) from None


def save_spec(spec: ExperimentSpec, path: str | Path) -> None:
    """Write ``spec`` as JSON or YAML (by suffix), every field included, in declaration order."""
    path = Path(path)
    data = spec.model_dump(mode="json")
    suffix = path.suffix.lower()
    if suffix == ".json":
        text = json.dumps(data, indent=2) + "\n"
    elif suffix in (".yaml", ".yml"):
        text = yaml.safe_dump(data, sort_keys=False)
    else:
        raise _unknown_suffix(path, suffix)
    path.write_text(text)
