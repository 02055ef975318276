"""benchmarks/reproduction/reproduce.py: the held-out families through regime.py's split, one
set of settings for every rig, cells as mean and spread over units (seeds x labeled draws)."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks" / "reproduction"))

import regime  # noqa: E402
import reproduce  # noqa: E402


def test_families_are_regime_heldout_and_tuning_seeds_are_refused(capsys):
    args = reproduce.parse_args([])
    assert args.families == list(regime.HELDOUT["families"])
    assert reproduce.family_seeds(args, "dome16") == (100, 101, 102)
    # The dino's first held-out draws informed a choice (docs/regimes.md, 2026-12-19): tuning now.
    assert reproduce.family_seeds(args, "dino") == (103, 104, 105)
    for family in regime.TUNING["families"]:
        for seed in regime.seeds_of("tuning", family):
            with pytest.raises(SystemExit):
                reproduce.parse_args(["--families", family, "--family-seeds", str(seed)])
            assert "held-out side" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        reproduce.parse_args(["--families", "dino", "--family-seeds", "101"])
    assert "('dino', 101)" in capsys.readouterr().err


def test_regime_refuses_the_other_side(capsys):
    with pytest.raises(SystemExit):
        regime.main(["--side", "tuning", "--families", "temple"])
    assert "['temple'] belong to the other side" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        regime.main(["--side", "heldout", "--families", "dino", "--seeds", "101"])
    assert "('dino', 101)" in capsys.readouterr().err


def test_no_per_rig_setting():
    with pytest.raises(SystemExit):
        reproduce.parse_args(["--set-for", "dome:lambda_s=0.6"])
    with pytest.raises(SystemExit):
        reproduce.parse_args(["--tolerance-px", "handheld=3"])


def test_dry_run_lists_every_unit_with_its_draws(capsys):
    assert reproduce.main(["--dry-run", "--rigs", "dome", "--seeds", "1", "--families", "dome16,temple",
                           "--family-seeds", "100,101", "--draws", "2"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("10 units")
    assert "dome16-s101-d1: run seed 1101" in out and "temple-s100: run seed 100, labeled [2, 3]" in out


def test_mean_rows_pair_gains_by_unit():
    def rows(no_aug, cross):
        return [{"method": "no_aug", "labeled": 2, "iou": no_aug, "pixel_acc": 0, "iou_full": 0, "pixel_acc_full": 0},
                {"method": "cross", "labeled": 2, "iou": cross, "pixel_acc": 0, "iou_full": 0, "pixel_acc_full": 0}]

    cells = reproduce.mean_rows({("dome16", 100, 0): rows(0.5, 0.6), ("dome16", 100, 1): rows(0.7, 0.72)})
    cross = next(r for r in cells if r["method"] == "cross")
    assert cross["seeds"] == 2 and cross["units"] == ["dome16-s100", "dome16-s100-d1"]
    assert cross["gain"] == pytest.approx(0.06) and cross["gain_values"] == pytest.approx([0.1, 0.02])
    assert cross["gain_std"] == pytest.approx(0.0565685, abs=1e-6)


def test_finished_only_reports_the_finished_cells_and_names_the_rest(tmp_path, capsys):
    out, doc = tmp_path / "reproduce", tmp_path / "report.md"
    tiny = ["--rigs", "", "--families", "dome16", "--family-seeds", "100", "--methods", "no_aug",
            "--preset", "tiny", "--size", "32", "--iterations", "2", "--jobs", "1", "--out", str(out)]
    assert reproduce.main([*tiny, "--labeled-families", "2,5", "--finished-only"]) == 1  # nothing trained yet
    assert "nothing to report" in capsys.readouterr().out
    assert not (out / "dome16-s100").exists()
    assert reproduce.main([*tiny, "--labeled-families", "2"]) == 0  # trains the 2-label cell only
    trained = sorted(p.name for p in (out / "dome16-s100").iterdir() if p.is_dir())
    capsys.readouterr()
    assert reproduce.main([*tiny, "--labeled-families", "2,5", "--finished-only", "--doc", str(doc)]) == 0
    printed = capsys.readouterr().out
    assert "not finished, left out of this report: dome16-s100 at 5" in printed
    assert sorted(p.name for p in (out / "dome16-s100").iterdir() if p.is_dir()) == trained  # nothing new trained
    report = doc.read_text()
    assert "**Not measured yet**" in report and "dome16-s100 at 5" in report
    assert "| dome16-s100 | 2 |" in report


def test_table1_handheld_has_its_own_counts_and_fig_acc_is_a_png(tmp_path):
    args = reproduce.parse_args([])
    assert reproduce.unit_counts(("handheld", 1, 0), args) == [2, 5, 7]  # the paper's Social
    assert reproduce.unit_counts(("dome", 1, 0), args) == [2, 5, 8]

    def row(method, labeled, iou):
        return {"method": method, "labeled": labeled, "iou": iou, "pixel_acc": iou + 0.2, "iou_full": iou,
                "pixel_acc_full": iou}

    results = {kind: reproduce.mean_rows({(kind, 1, 0): [row(m, k, 0.5 + 0.01 * k + (m == "cross") * 0.05)
                                                         for m in ("no_aug", "cross") for k in counts]})
               for kind, counts in (("dome", (2, 5, 8)), ("handheld", (2, 5, 7)))}
    head, _, no_aug, cross = reproduce.table_lines(results, ["dome", "handheld"], ["no_aug", "cross"], spread=True)
    assert "dome IoU@8" in head and "handheld IoU@7" in head and "handheld IoU@8" not in head
    assert cross.split(" | ")[1:4] == ["0.570", "0.600", "0.630"]  # dome's cross IoU at 2 / 5 / 8
    figure = tmp_path / "fig" / "acc.png"
    reproduce.write_figure(figure, results, ["dome", "handheld"], ["no_aug", "cross"])
    data = figure.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert not list(figure.parent.glob("*.tmp"))
