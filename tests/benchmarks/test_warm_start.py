"""benchmarks/warm_start.py in its smoke form: every seed trains a source, then the target from
scratch and from the source's checkpoint; the JSON and the doc section hold what was measured."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import warm_start  # noqa: E402


def test_the_smoke_form_measures_scratch_against_warm_and_writes_json_and_doc(tmp_path):
    doc = tmp_path / "warm-start.md"
    doc.write_text(f"# kept\n\n{warm_start.BEGIN}\nold\n{warm_start.END}\nafter\n")
    out, result = tmp_path / "runs", tmp_path / "warm.json"
    assert warm_start.main(["--smoke", "--out", str(out), "--json", str(result), "--doc", str(doc)]) == 0
    data = json.loads(result.read_text())
    assert [u["seed"] for u in data["units"]] == [100, 101]
    assert set(data["summary"]) == {"2", "4"}
    for unit in data["units"]:
        for kind in ("scratch", "warm"):
            assert set(unit[kind]) == {"2", "4"} and all(0 <= v <= 1 for v in unit[kind].values())
        # The warm run started from this seed's source checkpoint; the scratch run from nothing.
        warm = json.loads((out / f"warm-ring32-s{unit['seed']}" / "spec.json").read_text())
        scratch = json.loads((out / f"scratch-ring32-s{unit['seed']}" / "spec.json").read_text())
        assert warm["init"] == str(out / f"source-dome64-s{unit['seed']}" / "checkpoint.pt") and scratch["init"] is None
        assert warm["labeled_cameras"] == scratch["labeled_cameras"] and warm["seed"] == scratch["seed"]
    row = data["summary"]["4"]
    gains = [u["warm"]["4"] - u["scratch"]["4"] for u in data["units"]]
    assert row["warm_minus_scratch"][0] == pytest.approx(sum(gains) / len(gains))
    text = doc.read_text()
    assert text.startswith("# kept") and text.endswith("after\n") and "old" not in text
    assert "| 4 |" in text and "--smoke" in text


def test_families_must_be_synthetic_held_out_and_two(capsys):
    for argv, problem in ((["--source", "dino"], "synthetic family"), (["--target", "dome64"], "two families"),
                          (["--seeds", "0"], "held-out side")):
        with pytest.raises(SystemExit):
            warm_start.parse_args(argv)
        assert problem in capsys.readouterr().err
