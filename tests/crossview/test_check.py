"""`crossview check` and check_rig: the per-view calibration-and-mask check has power.

On the real dino (80x60 for speed): clean views pass, a camera turned by 1 degree about its
center is flagged and named as the culprit of the views it carves, a mask with its top half
erased makes the views it carves fail and is named as their culprit.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from crossview.check import ViewCheck, check_rig, cover_and_excess, format_table
from crossview.cli import main
from crossview.datasets.middlebury import load_ring, write_rig_folder
from tests.crossview.dino import VIEWS, damaged_rig_folder, small_dino, top_half_erased, turned


def test_cover_and_excess_definitions():
    mask = np.zeros((20, 20), bool)
    mask[5:15, 5:15] = True                      # eroded core: 8x8 = 64 pixels
    hull = np.zeros_like(mask)
    hull[5:15, 5:11] = True                      # covers core columns 6..10 -> 5 of 8
    hull[0:2, :] = True                          # 40 hull pixels outside the mask
    cover, excess = cover_and_excess(mask, hull)
    assert cover == pytest.approx(5 / 8)
    assert excess == pytest.approx(40 / (60 + 40))


def test_clean_dino_views_pass(middlebury_dir):
    dino = small_dino(middlebury_dir)
    views = ["dinoSR0007", "dinoSR0008", "dinoSR0009", "dinoSR0010"]
    results = check_rig(dino.cameras, dino.masks, dino.rig.roi, method="direct", views=views)
    assert [r.camera for r in results] == views
    assert all(r.passed and r.culprit is None for r in results), format_table(results, 0.99)


def test_turned_camera_is_flagged_and_named_culprit(middlebury_dir):
    dino = small_dino(middlebury_dir)
    cameras = [turned(c, 1.0) if c.name == "dinoSR0009" else c for c in dino.cameras]
    bad, neighbour = check_rig(cameras, dino.masks, dino.rig.roi, method="direct",
                               views=["dinoSR0009", "dinoSR0010"])
    table = format_table([bad, neighbour], 0.99)
    # The turned view's own mask falls off the others' hull, and no single source explains it.
    assert bad.verdict == "LOW COVER" and bad.cover < 0.95, table
    assert bad.cover_without_culprit < 0.99, table
    # Its wrong hull carves the neighbour; removing it restores the neighbour's cover.
    assert not neighbour.passed and neighbour.culprit == "dinoSR0009", table
    assert neighbour.cover_without_culprit >= 0.99, table


def test_damaged_mask_fails_the_views_it_carves_and_is_named(middlebury_dir):
    dino = small_dino(middlebury_dir)
    masks = dict(dino.masks, dinoSR0008=top_half_erased(dino.masks["dinoSR0008"]))
    results = {r.camera: r for r in check_rig(dino.cameras, masks, dino.rig.roi, method="direct",
                                               views=["dinoSR0007", "dinoSR0008", "dinoSR0009"])}
    table = format_table(list(results.values()), 0.99)
    for name in ("dinoSR0007", "dinoSR0009"):
        assert not results[name].passed and results[name].culprit == "dinoSR0008", table
        assert results[name].cover_without_culprit >= 0.99, table
    # The damaged view itself is still inside the others' hull (a smaller mask is covered), but
    # its hull is now loose: the excess shows it.
    assert results["dinoSR0008"].passed, table
    assert results["dinoSR0008"].excess > 2 * results["dinoSR0009"].excess, table


def test_check_rig_rejects_bad_inputs(middlebury_dir):
    dino = small_dino(middlebury_dir)
    with pytest.raises(ValueError, match="masks\\['dinoSR0002'\\]"):
        check_rig(dino.cameras, dict(dino.masks, dinoSR0002=np.zeros((10, 10), bool)), dino.rig.roi)
    with pytest.raises(ValueError, match="method"):
        check_rig(dino.cameras, dino.masks, dino.rig.roi, method="voxels")
    with pytest.raises(ValueError, match="views"):
        check_rig(dino.cameras, dino.masks, dino.rig.roi, views=["nope"])
    with pytest.raises(ValueError, match="at least two"):
        check_rig(dino.cameras, {"dinoSR0001": dino.masks["dinoSR0001"]}, dino.rig.roi)


def test_cli_on_a_written_dino_rig_folder_prints_every_view_and_passes(middlebury_dir, tmp_path, capsys):
    dino = load_ring(middlebury_dir / "dinoSparseRing")
    folder = write_rig_folder(dino, tmp_path / "dino")
    out = tmp_path / "check.json"
    code = main(["check", str(folder), "--size", "80x60", "--method", "direct", "--json", str(out)])
    printed = capsys.readouterr()
    assert code == 0, printed.out
    for name in dino.rig.names:
        assert sum(line.startswith(name) and line.rstrip().endswith("OK") for line in printed.out.splitlines()) == 1
    assert "16/16 views pass" in printed.out
    assert "[16/16]" in printed.err  # progress goes to stderr
    report = json.loads(out.read_text())
    assert report["passed"] is True and report["size"] == [80, 60]
    assert [v["camera"] for v in report["views"]] == dino.rig.names
    assert min(v["cover"] for v in report["views"]) >= 0.99


def test_cli_exits_1_on_a_damaged_mask_and_2_on_bad_arguments(middlebury_dir, tmp_path, capsys):
    folder = damaged_rig_folder(middlebury_dir, tmp_path / "damaged")
    assert main(["check", str(folder), "--method", "direct"]) == 1
    printed = capsys.readouterr().out
    assert "LOW COVER" in printed and "carved away by dinoSR0008" in printed
    assert all(name in printed for name in VIEWS) and "dinoSR0001" not in printed
    assert main(["check", str(tmp_path / "missing")]) == 2
    assert main(["check", str(folder), "--threshold", "1.5"]) == 2
    assert main(["check", str(folder), "--frame", "7"]) == 2
    with pytest.raises(SystemExit) as exit_info:
        main(["check", str(folder), "--size", "80by60"])
    assert exit_info.value.code == 2


def test_format_table_marks_empty_and_low_views():
    rows = [ViewCheck("a", 100, 1.0, 0.1, True),
            ViewCheck("b", 100, 0.5, 0.1, False, "c", 0.999),
            ViewCheck("d", 0, float("nan"), 0.0, False)]
    table = format_table(rows, 0.99)
    lines = table.splitlines()
    assert lines[1].endswith("OK") and "carved away by c" in lines[2] and "EMPTY MASK" in lines[3]
    assert lines[-1].startswith("1/3 views pass")
