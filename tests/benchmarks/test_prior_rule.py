"""benchmarks/reproduction/prior_rule.py applies docs/regimes.md's written rule, nothing else."""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks" / "reproduction"))

import prior_rule  # noqa: E402


def sweep(family_values: dict) -> tuple[dict, dict]:
    """P0 and P1 cells from {family: [(no_aug, prior0, cross0, prior1, cross1) per seed]}."""
    p0, p1 = {}, {}
    for family, seeds in family_values.items():
        for seed, (no_aug, prior0, cross0, prior1, cross1) in enumerate(seeds):
            for cells, method, iou in ((p0, "no_aug", no_aug), (p0, "prior", prior0), (p0, "cross", cross0),
                                       (p1, "prior", prior1), (p1, "cross", cross1)):
                cells[(family, seed, 5, method)] = {"iou": iou}
    return p0, p1


def test_p1_wins_when_it_fixes_handheld_and_keeps_cross(monkeypatch):
    monkeypatch.setattr(prior_rule, "RULE_FAMILIES", ("handheld32", "dome48"))
    p0, p1 = sweep({"handheld32": [(0.55, 0.40, 0.57, 0.56, 0.58), (0.56, 0.38, 0.57, 0.57, 0.575),
                                   (0.50, 0.45, 0.55, 0.51, 0.56)],
                    "dome48": [(0.77, 0.80, 0.82, 0.80, 0.82), (0.78, 0.81, 0.83, 0.81, 0.83),
                               (0.76, 0.79, 0.81, 0.795, 0.81)]})
    verdict = prior_rule.decide(p0, p1)
    assert verdict["passes_i"] == {"P0": 1, "P1": 2}
    assert verdict["default"].startswith("P1")


def test_p0_stays_when_cross_drops_on_one_family_beyond_its_spread(monkeypatch):
    monkeypatch.setattr(prior_rule, "RULE_FAMILIES", ("handheld32", "dome48"))
    p0, p1 = sweep({"handheld32": [(0.55, 0.40, 0.57, 0.56, 0.58), (0.56, 0.38, 0.57, 0.57, 0.575),
                                   (0.50, 0.45, 0.55, 0.51, 0.56)],
                    "dome48": [(0.77, 0.80, 0.82, 0.80, 0.78), (0.78, 0.81, 0.83, 0.81, 0.80),
                               (0.76, 0.79, 0.81, 0.795, 0.785)]})
    verdict = prior_rule.decide(p0, p1)
    assert not verdict["families"]["dome48"]["ii"]["pass"]
    assert verdict["default"].startswith("P0")
    assert "FAIL" in "\n".join(prior_rule.report(verdict))


def test_a_family_with_one_unit_has_no_spread_and_fails(monkeypatch):
    monkeypatch.setattr(prior_rule, "RULE_FAMILIES", ("handheld32",))
    p0, p1 = sweep({"handheld32": [(0.55, 0.40, 0.57, 0.56, 0.58)]})
    verdict = prior_rule.decide(p0, p1)
    assert verdict["families"]["handheld32"]["i_P1"] == {"units": 1, "mean": 0.56 - 0.55, "sd": None, "pass": False}
    assert verdict["default"].startswith("P0")


def test_no_default_until_every_family_of_the_sweep_is_measured():
    p0, p1 = sweep({"handheld32": [(0.55, 0.40, 0.57, 0.56, 0.58), (0.56, 0.38, 0.57, 0.57, 0.575),
                                   (0.50, 0.45, 0.55, 0.51, 0.56)]})
    verdict = prior_rule.decide(p0, p1)
    assert verdict["families"]["handheld32"]["i_P1"]["pass"]
    assert verdict["missing_families"] == ["dome48", "ring48", "dome16", "dino"]
    assert verdict["default"].startswith("undecided")


def test_cells_kept_in_a_json_join_a_folders(tmp_path, capsys):
    import json

    kept = tmp_path / "kept.json"
    kept.write_text(json.dumps({"cells": {
        "prior-p0": [{"family": "handheld32", "seed": s, "labeled": 5, "method": m, "iou": v}
                     for s, (n, p, c) in enumerate([(0.55, 0.40, 0.57), (0.56, 0.38, 0.57), (0.50, 0.45, 0.55)])
                     for m, v in (("no_aug", n), ("prior", p), ("cross", c))],
        "prior-p1": [{"family": "handheld32", "seed": s, "labeled": 5, "method": m, "iou": v}
                     for s, (p, c) in enumerate([(0.56, 0.58), (0.57, 0.575), (0.51, 0.56)])
                     for m, v in (("prior", p), ("cross", c))]}}))
    out = tmp_path / "verdict.json"
    assert prior_rule.main([str(tmp_path / "no-p0"), str(tmp_path / "no-p1"), "--cells", str(kept),
                            "--out", str(out)]) == 0
    verdict = json.loads(out.read_text())
    assert verdict["families"]["handheld32"]["i_P1"]["units"] == 3 and verdict["families"]["handheld32"]["i_P1"]["pass"]
    assert verdict["default"].startswith("undecided")  # four families of the sweep are not in
    assert "handheld32" in capsys.readouterr().out


def test_a_candidate_equal_to_p0_on_some_families_takes_their_p0_cells(tmp_path, capsys, monkeypatch):
    import json

    monkeypatch.setattr(prior_rule, "RULE_FAMILIES", ("handheld32", "dome48"))
    p0, p2 = sweep({"handheld32": [(0.55, 0.40, 0.57, 0.56, 0.58), (0.56, 0.38, 0.57, 0.57, 0.575),
                                   (0.50, 0.45, 0.55, 0.51, 0.56)],
                    "dome48": [(0.77, 0.80, 0.82, 0, 0), (0.78, 0.81, 0.83, 0, 0), (0.76, 0.79, 0.81, 0, 0)]})
    rows = lambda cells: [{"family": f, "seed": s, "labeled": k, "method": m, **c}  # noqa: E731
                          for (f, s, k, m), c in cells.items()]
    kept = tmp_path / "kept.json"
    kept.write_text(json.dumps({"cells": {"prior-p0": rows(p0),
                                          "prior-p1": rows({k: v for k, v in p2.items() if k[0] == "handheld32"})}}))
    out = tmp_path / "verdict.json"
    # dome48's P2 cells are not measured: prior_auto_k gave k = 0 on each of its units, so P2 trains
    # P0's prior there bit for bit and the rule reads P0's prior and cross cells as P2's.
    assert prior_rule.main(["none", "none", "--cells", str(kept), "--same-as-p0", "dome48",
                            "--candidate", "P2 (prior_robust: auto)", "--out", str(out)]) == 0
    verdict = json.loads(out.read_text())
    assert verdict["families"]["dome48"]["ii"]["mean"] == 0.0 and verdict["families"]["dome48"]["ii"]["pass"]
    assert verdict["families"]["dome48"]["i_P1"]["mean"] == verdict["families"]["dome48"]["i_P0"]["mean"]
    assert verdict["default"] == "P2 (prior_robust: auto)" and verdict["same_as_p0"] == ["dome48"]
    printed = capsys.readouterr().out
    assert "prior_P2 - no_aug" in printed and "P2 (prior_robust: auto)" in printed
    # A family named the same as P0 but with cells of its own measured is a contradiction: refused.
    assert prior_rule.main(["none", "none", "--cells", str(kept), "--same-as-p0", "handheld32"]) == 2
    # --p0-cells reads only a file's P0 cells (another candidate's sweep file): nothing to contradict.
    assert prior_rule.main(["none", "none", "--p0-cells", str(kept), "--same-as-p0", "handheld32,dome48",
                            "--candidate", "P2 (prior_robust: auto)", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["families"]["handheld32"]["ii"]["mean"] == 0.0
