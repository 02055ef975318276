"""benchmarks/reproduction/speed_rule.py: issue 24's S1 rule as docs/regimes.md wrote it, on
made-up cells (the rule, not a measurement): a candidate that loses on one cell by more than its
spread fails (ii); (a) reads step_cost's ratios; the fallback needs the 25% cut everywhere."""
from __future__ import annotations

import json

from tests.benchmarks.scripts import load_script


def rule():
    return load_script("benchmarks/reproduction/speed_rule.py")


def cells(offset=0.0, bad=None):
    out = {}
    for f, counts in rule().SWEEP.items():
        for k in counts:
            for seed, noise in zip((0, 1, 2), (0.01, -0.01, 0.0)):
                for m in ("prior", "cross"):
                    iou = 0.7 + noise + offset - (0.05 if bad == (f, k, m) else 0.0)
                    out[(f, seed, k, m)] = {"iou": iou}
    return out


def step_cost(s1a=(3.0, 0.2), s1b=(1.9, 0.5)):
    fam = {"cross": {"S0": {"seconds_per_step": 1.0, "cross_over_no_aug": 4.0},
                     "S1a": {"seconds_per_step": 1 - s1a[1], "cross_over_no_aug": s1a[0]},
                     "S1b": {"seconds_per_step": 1 - s1b[1], "cross_over_no_aug": s1b[0]}}}
    return {"families": {"dome48": fam, "ring48": fam}}


def test_a_candidate_level_with_s0_and_within_2x_becomes_the_default():
    verdict = rule().decide(cells(), {"S1a": cells(), "S1b": cells()}, step_cost())
    assert verdict["candidates"]["S1b"] == {"ii": True, "a": True, "cut_25": True, "mean_ratio": 1.9}
    assert verdict["candidates"]["S1a"]["a"] is False and verdict["default"] == "S1b"


def test_one_cell_lost_by_more_than_its_spread_fails_ii():
    verdict = rule().decide(cells(), {"S1a": cells(), "S1b": cells(bad=("dino", 3, "prior"))}, step_cost())
    assert not verdict["cells"]["S1b"]["dino L3 prior"]["pass"] and verdict["candidates"]["S1b"]["ii"] is False
    # S1a passes (ii) but neither (a) nor the 25% cut (0.2): S0 stays.
    assert verdict["default"] == "S0"


def test_without_2x_the_fastest_passing_candidate_needs_the_25_percent_cut():
    slow = step_cost(s1a=(3.0, 0.3), s1b=(2.2, 0.5))
    verdict = rule().decide(cells(), {"S1a": cells(), "S1b": cells()}, slow)
    assert verdict["default"] == "S1b" and "2x stays open" in verdict["why"]
    missing = rule().decide(cells(), {"S1a": {}, "S1b": {}}, slow)
    assert missing["default"] == "S0"  # no cells: every cell fails


def test_cells_are_read_from_a_results_json(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"cells": {"tune": [{"family": "dino", "seed": 0, "labeled": 2, "method": "cross",
                                                    "iou": 0.9}]}}))
    assert rule().load_setting([f"{path}:tune"]) == {("dino", 0, 2, "cross"): {"family": "dino", "seed": 0,
                                                                              "labeled": 2, "method": "cross", "iou": 0.9}}
