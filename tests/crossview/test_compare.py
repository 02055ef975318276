"""`compare`'s grid keeps a finished run only when its spec is unchanged, old spec files included."""
from __future__ import annotations

import json

import pytest

from tests.crossview.train.runs import tiny_spec, write_rig


@pytest.fixture(scope="module")
def rig_dir(tmp_path_factory):
    return write_rig(tmp_path_factory.mktemp("rig") / "dome")


OLD_FIELDS = {"soft": {"source_push": "labeled", "unlabeled_bound": "soft"},
              "binary": {"source_push": "labeled", "unlabeled_bound": "binary"},
              "soft_raises_sources": {"source_push": "all", "unlabeled_bound": "soft"}}


def test_compare_keeps_a_finished_run_only_when_its_spec_is_unchanged(rig_dir, tmp_path):
    """Rerunning a grid into the same folder keeps runs of the same spec and retrains those whose
    spec changed, so a table never mixes results of other settings."""
    from crossview.compare import run_grid

    base = tiny_spec(rig_dir, iterations=3, eval_interval=3, record_views=0)
    messages = []
    run_grid(base, ["no_aug", "cross"], [2], tmp_path, pool="all", progress=False, log=messages.append)
    assert not any("kept" in m for m in messages)

    messages.clear()
    run_grid(base, ["no_aug", "cross"], [2], tmp_path, pool="all", progress=False, log=messages.append)
    assert sum("kept finished run" in m for m in messages) == 2

    messages.clear()
    changed = base.model_copy(update={"lambda_s": 0.5})
    rows = run_grid(changed, ["no_aug", "cross"], [2], tmp_path, pool="all", progress=False, log=messages.append)
    # Any field counts, even one a method does not read: no_aug is retrained too.
    assert not any("kept finished run" in m for m in messages)
    assert sum("training it again" in m for m in messages) == 2
    saved = json.loads((tmp_path / "cross-L2" / "spec.json").read_text())
    assert saved["lambda_s"] == 0.5 and {r["method"] for r in rows} == {"no_aug", "cross"}


def _write_old_form(spec_path, **overrides) -> None:
    """Rewrite a run's spec.json as crossview wrote it before cross_supervision."""
    data = json.loads(spec_path.read_text())
    if "cross_supervision" in data:  # a kept run's spec.json stays as it was written
        choice = data.pop("cross_supervision")
        data.update(triplet_min_labeled=choice["labeled_per_triplet"], triplet_labeled_belief=choice["labeled_belief"],
                    unlabeled_target_weight="uniform", **OLD_FIELDS[choice["unlabeled_bound"]])
    data.update(overrides)
    spec_path.write_text(json.dumps(data))


def test_compare_keeps_finished_runs_whose_old_spec_means_the_same(rig_dir, tmp_path):
    """A run folder finished before cross_supervision (its spec.json in the old fields) is kept
    when the old fields mean this grid's choices, and trained again when they do not."""
    from crossview.compare import run_grid

    base = tiny_spec(rig_dir, iterations=3, eval_interval=3, record_views=0, cross_supervision={"unlabeled_bound": "binary"})
    run_grid(base, ["no_aug", "cross"], [2], tmp_path, pool="all", progress=False, log=lambda m: None)
    for method in ("no_aug", "cross"):
        _write_old_form(tmp_path / f"{method}-L2" / "spec.json")
    assert "source_push" in (tmp_path / "cross-L2" / "spec.json").read_text()
    messages = []
    run_grid(base, ["no_aug", "cross"], [2], tmp_path, pool="all", progress=False, log=messages.append)
    assert sum("kept finished run" in m for m in messages) == 2

    _write_old_form(tmp_path / "cross-L2" / "spec.json", unlabeled_bound="soft")  # another choice
    messages.clear()
    run_grid(base, ["no_aug", "cross"], [2], tmp_path, pool="all", progress=False, log=messages.append)
    assert [m.split(":")[0] for m in messages if "kept finished run" in m] == ["[1/2] no_aug-L2"]
    assert any("cross-L2: the finished run" in m and "training it again" in m for m in messages)


# --- several classes (docs/multiclass.md) ----------------------------------------------------

ONE_CLASS_ROWS = [{"method": m, "labeled": k, "iou": 0.5 + 0.1 * i + 0.01 * k, "pixel_acc": 0.9, "iou_full": 0.4,
                   "pixel_acc_full": 0.95, "views": 4, "seconds_per_iteration": 0.1, "transfer_forward_share": 0.2,
                   "run": f"{m}-L{k}"} for i, m in enumerate(("no_aug", "cross")) for k in (2, 5)]


def test_table_1_of_one_class_has_no_class_block_and_its_csv_todays_columns(tmp_path):
    from crossview.compare import format_table, write_outputs

    table = format_table(ONE_CLASS_ROWS, ("no_aug", "cross"), (2, 5))
    assert len(table.splitlines()) == 4 and "class" not in table
    write_outputs(ONE_CLASS_ROWS, ("no_aug", "cross"), (2, 5), tmp_path, title="t")
    header = (tmp_path / "results.csv").read_text().splitlines()[0]
    assert header == ("method,labeled,iou,pixel_acc,iou_full,pixel_acc_full,views,seconds_per_iteration,"
                      "transfer_forward_share,run")


def test_table_1_of_classes_gives_the_mean_and_each_class(tmp_path):
    import csv

    from crossview.compare import format_table, write_outputs

    rows = [dict(r, **{"iou/animal1": r["iou"] + 0.05, "iou/animal2": r["iou"] - 0.05,
                       "iou_full/animal1": 0.3, "iou_full/animal2": 0.2}) for r in ONE_CLASS_ROWS]
    table = format_table(rows, ("no_aug", "cross"), (2, 5))
    lines = table.splitlines()
    cross_a2 = next(line for line in lines if line.strip().startswith("Cross animal2"))
    assert [float(v) for v in cross_a2.split("|")[1:]] == [round(0.6 + 0.02 - 0.05, 3), round(0.6 + 0.05 - 0.05, 3)]
    assert sum("animal1" in line for line in lines) == 2  # one row per method
    write_outputs(rows, ("no_aug", "cross"), (2, 5), tmp_path, title="t")
    with open(tmp_path / "results.csv") as fh:
        read = list(csv.DictReader(fh))
    assert list(read[0])[7:11] == ["iou/animal1", "iou/animal2", "iou_full/animal1", "iou_full/animal2"]
    assert float(read[3]["iou/animal1"]) == rows[3]["iou/animal1"]



def test_the_plot_of_a_comparison_with_no_results_says_so_and_warns_nothing(tmp_path):
    """A comparison whose runs have not finished is plotted too (server/api/results.py's chart):
    its axes say there is nothing yet, and matplotlib is not asked for a legend of no curves
    (which warned, in the suite's output)."""
    import warnings

    import cv2
    import matplotlib.pyplot as plt

    from crossview.compare import NO_RESULTS_YET, chart, plot

    unfinished = [{"method": "cross", "labeled": 1, "iou": None, "pixel_acc": None}]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plot(unfinished, ["no_aug", "cross"], [1, 2], tmp_path / "empty.png", "nothing yet")
    assert cv2.imread(str(tmp_path / "empty.png")) is not None
    assert not plt.get_fignums()  # closed

    empty = chart(unfinished, ["no_aug", "cross"], [1, 2], "nothing yet")
    one = chart([{"method": "no_aug", "labeled": 1, "iou": 0.5, "pixel_acc": 0.9}], ["no_aug"], [1], "one")
    try:
        assert [[t.get_text() for t in ax.texts] for ax in empty.axes] == [[NO_RESULTS_YET], [NO_RESULTS_YET]]
        assert empty.axes[0].get_legend() is None
        assert [[t.get_text() for t in ax.texts] for ax in one.axes] == [[], []]
        assert [t.get_text() for t in one.axes[0].get_legend().get_texts()] == ["No aug"]
    finally:
        plt.close("all")
