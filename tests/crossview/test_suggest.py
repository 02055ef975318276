"""crossview/suggest.py (docs/suggest.md's rule), `crossview suggest` offline, and benchmarks/suggest.py --smoke.

The terms are checked on hand-made maps (exact fractions), the greedy choice on hand-placed
cameras (coverage recomputed after each pick, ties by (frame, camera)); a tiny trained run checks
the whole path: deterministic, never a labeled view, the count bounded, and the command's exits.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from crossview.suggest import ViewTerms, select, view_terms

REPO = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}


def test_view_terms_are_the_exact_shares_of_prediction_and_hull():
    prob = torch.zeros(4, 4)
    prob[0, :] = 0.9          # predicted: row 0 (4 pixels)
    bound = torch.zeros(4, 4, dtype=torch.bool)
    bound[0, :2] = True       # hull: 2 of them, plus row 1 (4 more)
    bound[1, :] = True
    counted = torch.ones(4, 4, dtype=torch.bool)
    excess, loose, unsure = view_terms(prob, bound, counted)
    assert excess == pytest.approx(2 / 4)       # 2 predicted pixels outside the hull
    assert loose == pytest.approx(4 / 6)        # row 1 of the 6 hull pixels is left out
    # 4 P (1 - P) over prediction or hull (8 pixels): 4 at 0.9 -> 0.36, 4 at 0 -> 0.
    assert unsure == pytest.approx(4 * 0.36 / 8)
    # Padding (not counted) is neither prediction nor hull.
    counted[0, 2:] = False
    excess, _, _ = view_terms(prob, bound, counted)
    assert excess == 0.0
    # No hull: everything is allowed, so nothing is excess and the counted pixels are the bound.
    excess, loose, _ = view_terms(prob, None, torch.ones(4, 4, dtype=torch.bool))
    assert (excess, loose) == (0.0, pytest.approx(12 / 16))


def ring(n: int) -> np.ndarray:
    angles = np.radians(np.arange(n) * 360.0 / n)
    return np.stack([np.cos(angles), np.sin(angles), np.zeros(n)], axis=1) * 3.0


def terms(names, gain=0.0, frame=0):
    return [ViewTerms(frame, n, gain, gain, gain, True) for n in names]


def test_coverage_is_recomputed_after_each_pick_so_picks_spread_out():
    names = [f"cam{i:02d}" for i in range(16)]   # 22.5 degrees apart on a ring
    chosen = select(terms(names[1:]), names, ring(16), np.zeros(3), ["cam00"], 3)
    # Equal gains: spread is full from 45 degrees on, so the first camera that far (by name), then
    # the first 45 degrees from both: cam03 is 22.5 from cam02 once cam02 is taken.
    assert [s.camera for s in chosen] == ["cam02", "cam04", "cam06"]
    assert [s.nearest_degrees for s in chosen] == [45.0, 45.0, 45.0]
    assert all(s.score == 0.5 for s in chosen)
    assert chosen[0].reason == "no labeled camera within 45°"
    # With two picks taken, cam01 (22.5 degrees from cam00) is half as far as it needs to be.
    later = select(terms(["cam01"]), names, ring(16), np.zeros(3), ["cam00"], 1)
    assert later[0].score == 0.25 and later[0].nearest_degrees == 22.5


def test_gain_decides_among_cameras_equally_far_and_the_score_is_the_rule():
    names = [f"cam{i:02d}" for i in range(8)]
    views = terms(["cam02"], 0.2) + terms(["cam06"], 0.8)
    chosen = select(views, names, ring(8), np.zeros(3), ["cam00", "cam04"], 2)
    assert [s.camera for s in chosen] == ["cam06", "cam02"]
    assert chosen[0].score == round(0.5 * 0.8 + 0.5 * 1.0, 6)   # 90 degrees >= 45: spread 1
    # cam02 after cam06: still 90 degrees from every taken camera.
    assert chosen[1].score == round(0.5 * 0.2 + 0.5 * 1.0, 6)
    assert "80% of the prediction lies outside the labeled views' hull" in chosen[0].reason


def test_ties_go_to_the_smaller_frame_then_camera_and_the_order_never_depends_on_input_order():
    names = ["a", "b"]
    centers = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    views = [ViewTerms(f, c, 0.5, 0.5, 0.5, True) for f in (3, 1, 2) for c in ("b", "a")]
    first = select(views, names, centers, np.zeros(3), [], 6)
    again = select(list(reversed(views)), names, centers, np.zeros(3), [], 6)
    assert first == again
    assert (first[0].frame, first[0].camera) == (1, "a")
    assert first[0].reason.startswith("no camera is labeled yet")
    # A camera already taken in another frame is 0 degrees away: its other frames come last.
    assert (first[1].frame, first[1].camera) == (1, "b")
    assert "labeled in another frame" in first[2].reason
    with pytest.raises(ValueError, match="count"):
        select(views, names, centers, np.zeros(3), [], 0)


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """benchmarks/suggest.py --smoke: a tiny rig, a base run and both arms, in seconds."""
    out = tmp_path_factory.mktemp("suggest-smoke")
    done = subprocess.run([sys.executable, str(REPO / "benchmarks" / "suggest.py"), "--smoke", "--out", str(out)],
                          capture_output=True, text=True, timeout=600, env=ENV)
    assert done.returncode == 0, done.stderr[-3000:]
    return out, done.stdout


def test_the_benchmark_smoke_trains_every_arm_and_reports_the_gain(smoke):
    out, stdout = smoke
    report = json.loads((out / "suggest.json").read_text())
    (unit,) = report["units"]
    assert {(r["method"], r["arm"]) for r in unit["rows"]} == {
        (m, a) for m in ("no_aug", "cross") for a in ("suggested", "random0", "random1")}
    suggested = {s["camera"] for s in unit["suggestions"]}
    assert len(suggested) == 3 and not suggested & set(unit["labeled"])
    assert not suggested & set(unit["evaluated"])       # candidates come from the pool only
    assert all(0.0 <= r["iou"] <= 1.0 for r in unit["rows"])
    assert "| smoke | no_aug | 1 |" in stdout and "| smoke | cross | 1 |" in stdout
    # --collect reports the same from the run folders alone (a partial measurement's report).
    collected = subprocess.run([sys.executable, str(REPO / "benchmarks" / "suggest.py"), "--collect", "--out", str(out)],
                               capture_output=True, text=True, timeout=300, env=ENV)
    assert collected.returncode == 0, collected.stderr[-2000:]
    assert collected.stdout.strip() == stdout.strip()


def crossview(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "crossview", *args], capture_output=True, text=True, timeout=300,
                          env=ENV)


def test_suggest_offline_is_deterministic_and_never_names_a_labeled_view(smoke):
    out, _ = smoke
    base = out / "smoke-s0" / "base"
    first = crossview("suggest", str(base), "--count", "4", "--json")
    assert first.returncode == 0, first.stderr
    items = json.loads(first.stdout)["suggestions"]
    labeled = json.loads((base / "spec.json").read_text())["labeled_cameras"]
    assert len(items) == 4 and not {s["camera"] for s in items} & set(labeled)
    # Greedy: a pick only lowers the spread of the rest, so scores never rise down the list.
    assert [s["score"] for s in items] == sorted((s["score"] for s in items), reverse=True)
    again = crossview("suggest", str(base), "--count", "4", "--json")
    assert json.loads(again.stdout) == json.loads(first.stdout)
    table = crossview("suggest", str(base), "--count", "2")
    lines = table.stdout.strip().splitlines()
    assert lines[0].split() == ["frame", "camera", "score", "reason"] and len(lines) == 3
    assert lines[1].split()[1] == items[0]["camera"]


@pytest.mark.parametrize("args, message", [
    (["--count", "0"], "crossview suggest: error: --count: expected 1 to 100, got 0"),
    (["--count", "101"], "crossview suggest: error: --count: expected 1 to 100, got 101"),
])
def test_a_count_out_of_bounds_exits_2_naming_it(smoke, args, message):
    out, _ = smoke
    done = crossview("suggest", str(out / "smoke-s0" / "base"), *args)
    assert (done.returncode, done.stderr.strip()) == (2, message)


def test_a_folder_without_checkpoint_or_rig_exits_1_in_one_line(smoke, tmp_path):
    out, _ = smoke
    done = crossview("suggest", str(tmp_path))
    assert (done.returncode, done.stderr.strip()) == (1, f"crossview suggest: error: run {tmp_path}: no checkpoint.pt "
                                                         "(a run folder of crossview train, compare or pull)")
    done = crossview("suggest", str(out / "smoke-s0" / "base"), "--rig", str(tmp_path))
    assert done.returncode == 1 and done.stderr.startswith(f"crossview suggest: error: --rig: {tmp_path} has no rig.json")
    remote = crossview("suggest", "seven", "--server", "http://127.0.0.1:9")
    assert (remote.returncode, remote.stderr.strip()) == (
        2, "crossview suggest: error: run: with --server, expected a run id >= 1, got 'seven'")
