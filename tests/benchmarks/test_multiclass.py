"""benchmarks/multiclass.py in its smoke form (seconds): both families run no_aug and cross, the
table gives the mean IoU and each class per method and their difference, the JSON says so."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def script():
    spec = importlib.util.spec_from_file_location("benchmarks_multiclass", REPO / "benchmarks" / "multiclass.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_smoke_form_reports_each_class_of_each_family(tmp_path, capsys):
    multiclass = script()
    results = tmp_path / "multiclass.json"
    assert multiclass.main(["--smoke", "--out", str(tmp_path / "runs"), "--results", str(results)]) == 0
    out = capsys.readouterr().out
    data = json.loads(results.read_text())
    assert data["smoke"] and set(data["summary"]) == {"pair24", "trio24"}
    trio = data["summary"]["trio24"]
    assert trio["keys"] == ["iou", "iou/animal1", "iou/animal2", "iou/animal3"]
    for method in ("no_aug", "cross"):
        row = trio[method]
        classes = [row[k]["mean"] for k in trio["keys"][1:]]
        assert row["iou"]["mean"] == pytest.approx(sum(classes) / 3)
    assert trio["cross - no_aug"]["iou"]["mean"] == pytest.approx(trio["cross"]["iou"]["mean"]
                                                                 - trio["no_aug"]["iou"]["mean"])
    assert "| trio24 (seeds 100, L2) | mean IoU | animal1 | animal2 | animal3 |" in out
    assert sum(line.startswith("| cross - no_aug |") for line in out.splitlines()) == 2
    assert {r["labeled"] for r in data["runs"]["pair24-s100"]} == {2}


def test_a_seed_of_the_other_side_is_refused(capsys):
    with pytest.raises(SystemExit):
        script().main(["--seeds", "0", "--smoke"])
    assert "other side" in capsys.readouterr().err
