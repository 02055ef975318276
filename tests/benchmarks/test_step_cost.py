"""benchmarks/training/step_cost.py in its smoke form: one row per candidate with positive
timings, the skipped views' candidate refused when its fields are not a valid spec, and a
malformed candidate a clear exit, not a traceback."""
from __future__ import annotations

import json

import pytest

from tests.benchmarks.scripts import load_script


def step_cost():
    return load_script("benchmarks/training/step_cost.py")


def test_smoke_form_times_every_candidate(tmp_path, capsys):
    module = step_cost()
    out = tmp_path / "cost.json"
    assert module.main(["--smoke", "--rigs", str(tmp_path / "rigs"), "--out", str(out)]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| smoke |")]
    assert [row.split("|")[2].strip() for row in rows] == list(module.DEFAULT_CANDIDATES)
    report = json.loads(out.read_text())["families"]["smoke"]
    assert report["no_aug"]["seconds_per_step"] > 0
    assert all(c["seconds_per_step"] > 0 and 0 < c["transfer_forward_share"] < 1 for c in report["cross"].values())


def test_candidate_fields_merge_into_the_cross_supervision_and_are_validated(tmp_path):
    from crossview.train.spec import ExperimentSpec
    from crossview.train.spec.errors import SpecError

    module = step_cost()
    spec = ExperimentSpec(rig=str(tmp_path), method="cross", labeled_count=2, cross_supervision={"unlabeled_bound": "binary"})
    merged = module.with_fields(spec, module.DEFAULT_CANDIDATES["S1b"])
    assert (merged.triplet_batch, merged.cross_supervision.forward_labeled, merged.cross_supervision.unlabeled_bound) \
        == (1, False, "binary")
    with pytest.raises(SpecError, match="labeled_belief 'mask'"):
        module.with_fields(spec, {"cross_supervision": {"forward_labeled": False, "labeled_belief": "prediction"}})


@pytest.mark.parametrize("text, words", [("S1", "NAME:JSON"), ("1x:{}", "identifier"), ("a:{", "not JSON"),
                                         ("a:[1]", "JSON object")])
def test_a_malformed_candidate_exits_naming_it(text, words):
    with pytest.raises(SystemExit, match=words):
        step_cost().parse_candidate(text)
