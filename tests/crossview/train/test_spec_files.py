"""Spec files: save_spec and load_spec round-trip JSON and YAML, and every problem names the
file and the field."""
from __future__ import annotations

import json

import pytest

from crossview.train.spec import SpecError, load_spec, save_spec, spec_from_dict
from tests.crossview.train.specs import make


@pytest.mark.parametrize("suffix", [".json", ".yaml", ".yml"])
def test_file_round_trip(tmp_path, suffix):
    spec = make(name="monkey-2", frames=[0, 3, 5], labeled_cameras=["cam01", "cam04"], lr=3e-4,
                method="prior", lambda_p=0.25, device="cpu")
    path = tmp_path / f"spec{suffix}"
    save_spec(spec, path)
    assert load_spec(path) == spec


def test_load_reports_file_and_field(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"rig": "r", "labeled_count": 2, "lr": -1}))
    with pytest.raises(SpecError, match=r"bad\.json.*'lr'"):
        load_spec(path)
    (tmp_path / "s.toml").write_text("")
    with pytest.raises(SpecError, match="suffix"):
        load_spec(tmp_path / "s.toml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(SpecError, match="mapping"):
        load_spec(tmp_path / "list.yaml")
    (tmp_path / "broken.yaml").write_text("rig: [unclosed\n")
    with pytest.raises(SpecError, match="parse"):
        load_spec(tmp_path / "broken.yaml")
    with pytest.raises(FileNotFoundError):
        load_spec(tmp_path / "missing.json")
    with pytest.raises(SpecError):
        spec_from_dict(["not", "a", "dict"])

