"""The command line: `crossview train` and `crossview compare` end to end."""
from __future__ import annotations

import json

from tests.crossview.train.runs import tiny_spec


def test_command_line_train_and_compare(rig_dir, tmp_path, capsys):
    from crossview.cli import main
    from crossview.train.spec import save_spec

    spec_path = tmp_path / "spec.yaml"
    save_spec(tiny_spec(rig_dir, method="no_aug", iterations=4), spec_path)
    assert main(["train", str(spec_path), "--out", str(tmp_path / "one"), "--quiet", "--iterations", "3"]) == 0
    assert json.loads((tmp_path / "one" / "result.json").read_text())["iterations"] == 3

    assert main(["train", str(spec_path), "--out", str(tmp_path / "bad"), "--size", "8"]) == 2
    assert "input_size" in capsys.readouterr().err

    rc = main(["compare", "--rig", str(rig_dir), "--methods", "no_aug,cross", "--labeled", "1,2",
               "--label-pool", "all", "--spec", str(spec_path), "--out", str(tmp_path / "grid"),
               "--quiet", "--iterations", "3"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "No aug" in out and "Cross" in out and "IoU@1" in out and "Acc@2" in out
    rows = json.loads((tmp_path / "grid" / "results.json").read_text())["runs"]
    assert {(r["method"], r["labeled"]) for r in rows} == {("no_aug", 1), ("no_aug", 2), ("cross", 1), ("cross", 2)}
    one = next(r for r in rows if r["labeled"] == 1)["labeled_cameras"]
    two = next(r for r in rows if r["labeled"] == 2)["labeled_cameras"]
    assert set(one) < set(two)  # nested draws: a controlled comparison
    assert (tmp_path / "grid" / "results.png").stat().st_size > 0
    assert (tmp_path / "grid" / "cross-L2" / "run.rrd").exists()
    assert (tmp_path / "grid" / "cross-L2" / "checkpoint.pt").exists()

    assert main(["compare", "--rig", str(rig_dir), "--methods", "bogus", "--out", str(tmp_path / "x")]) == 2
    assert "--methods" in capsys.readouterr().err


def test_a_spec_file_with_the_old_cross_fields_trains_from_the_command_line(rig_dir, tmp_path, capsys):
    """`crossview train` reads a spec file written with the L_S fields of before
    cross_supervision, and one with a rejected option fails naming the field."""
    from crossview.cli import main
    from crossview.train.spec import save_spec

    save_spec(tiny_spec(rig_dir, iterations=2), tmp_path / "new.json")
    old = json.loads((tmp_path / "new.json").read_text())
    del old["cross_supervision"]
    old.update(triplet_min_labeled=0, triplet_labeled_belief="prediction", source_push="all",
               unlabeled_bound="soft", unlabeled_target_weight="uniform")
    (tmp_path / "old.json").write_text(json.dumps(old))
    assert main(["train", str(tmp_path / "old.json"), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    saved = json.loads((tmp_path / "run" / "spec.json").read_text())
    assert saved["cross_supervision"] == {"labeled_per_triplet": 0, "labeled_belief": "prediction",
                                          "unlabeled_bound": "soft_raises_sources", "forward_labeled": True}
    (tmp_path / "rejected.json").write_text(json.dumps({**old, "unlabeled_target_weight": "labeled_sources"}))
    assert main(["train", str(tmp_path / "rejected.json"), "--out", str(tmp_path / "no"), "--quiet"]) == 2
    assert "'unlabeled_target_weight'" in capsys.readouterr().err
