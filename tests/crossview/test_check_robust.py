"""`crossview check --robust K` / check_rig(robust=K): the check under the robust hull.

On the real dino (80x60, as tests/crossview/test_check.py): a mask with its top half erased
fails the views it carves under the exact hull and not under robust 1; a camera turned by one
degree fails its neighbour under the exact hull and not under robust 1; the table and the JSON
say which hull was used.
"""
from __future__ import annotations

import json

import pytest

from crossview.check import check_rig, flag_views, format_table
from crossview.cli import main
from tests.crossview.dino import damaged_rig_folder, small_dino, top_half_erased, turned


def test_robust_check_tolerates_one_damaged_mask(middlebury_dir):
    dino = small_dino(middlebury_dir)
    masks = dict(dino.masks, dinoSR0008=top_half_erased(dino.masks["dinoSR0008"]))
    views = ["dinoSR0007", "dinoSR0009"]
    exact = check_rig(dino.cameras, masks, dino.rig.roi, method="direct", views=views, find_culprits=False)
    robust = check_rig(dino.cameras, masks, dino.rig.roi, method="direct", views=views, robust=1)
    assert not any(r.passed for r in exact), format_table(exact, 0.99)
    assert all(r.passed for r in robust), format_table(robust, 0.99, 1)
    assert all(r.cover >= e.cover for r, e in zip(robust, exact))


def test_robust_check_tolerates_one_turned_camera(middlebury_dir):
    dino = small_dino(middlebury_dir)
    cameras = [turned(c, 1.0) if c.name == "dinoSR0009" else c for c in dino.cameras]
    exact, = check_rig(cameras, dino.masks, dino.rig.roi, method="direct", views=["dinoSR0010"],
                       find_culprits=False)
    robust, = check_rig(cameras, dino.masks, dino.rig.roi, method="direct", views=["dinoSR0010"], robust=1)
    assert not exact.passed and robust.passed, (exact, robust)


def test_cli_robust_option_passes_the_damaged_rig_and_says_so(middlebury_dir, tmp_path, capsys):
    folder = damaged_rig_folder(middlebury_dir, tmp_path / "damaged")
    assert main(["check", str(folder), "--method", "direct"]) == 1
    plain = capsys.readouterr().out
    assert "robust" not in plain
    out = tmp_path / "check.json"
    assert main(["check", str(folder), "--method", "direct", "--robust", "1", "--json", str(out)]) == 0
    printed = capsys.readouterr()
    last = printed.out.strip().splitlines()[-1]
    assert last.startswith("4/4 views pass") and "more than 1 sources say background" in last, printed.out
    assert "robust 1" in printed.err
    assert json.loads(out.read_text())["robust"] == 1
    assert main(["check", str(folder), "--robust", "-1"]) == 2


# ------------------------------------------------------------------------------ per-view rule
def test_per_view_rule_leaves_out_the_damaged_mask_only(middlebury_dir):
    dino = small_dino(middlebury_dir)
    assert flag_views(dino.cameras, dino.masks, dino.rig.roi, method="direct") == ()
    masks = dict(dino.masks, dinoSR0008=top_half_erased(dino.masks["dinoSR0008"]))
    results = check_rig(dino.cameras, masks, dino.rig.roi, method="direct", robust="views", find_culprits=False)
    assert [r.camera for r in results if r.left_out] == ["dinoSR0008"]
    assert all(r.passed for r in results), format_table(results, 0.99, "views")


def test_cli_per_view_rule_names_the_views_it_leaves_out(middlebury_dir, tmp_path, capsys):
    folder = damaged_rig_folder(middlebury_dir, tmp_path / "damaged")
    out = tmp_path / "check.json"
    assert main(["check", str(folder), "--method", "direct", "--robust", "views", "--json", str(out)]) == 0
    printed = capsys.readouterr()
    last = printed.out.strip().splitlines()[-1]
    assert last == "4/4 views pass (cover >= 0.99; per-view rule: 1 view(s) left out as sources: dinoSR0008)", \
        printed.out
    assert "LEFT OUT as a source" in printed.out
    report = json.loads(out.read_text())
    assert report["robust"] == "views" and report["left_out"] == ["dinoSR0008"]
    assert [v["left_out"] for v in report["views"]] == [False, True, False, False]
    assert main(["check", str(folder), "--robust", "views", "--budget", "0"]) == 1  # nothing may be left out
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:  # argparse refuses it
        main(["check", str(folder), "--robust", "some"])
    assert exit_info.value.code == 2
    assert main(["check", str(folder), "--budget", "1"]) == 2  # --budget needs --robust views
