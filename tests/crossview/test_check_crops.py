"""`crossview check --crops SIZE`: the check in the crops training makes (issue 11, point 1)."""
from __future__ import annotations

import json

from crossview.cli import main


def test_check_in_training_crops_of_a_tight_rig(tmp_path, capsys):
    from crossview.synth import make_scene

    rig = tmp_path / "dome"
    make_scene(rig="dome", cameras=8, frames=1, size=(160, 120), seed=3, zoom=3.0).write(rig)
    report = tmp_path / "crops.json"
    assert main(["check", str(rig), "--crops", "64", "--method", "direct", "--json", str(report)]) == 0
    captured = capsys.readouterr()
    assert "in 64 px training crops" in captured.err and "8/8 views pass" in captured.out
    saved = json.loads(report.read_text())
    assert saved["size"] == [64, 64] and all(v["cover"] >= 0.99 for v in saved["views"])
