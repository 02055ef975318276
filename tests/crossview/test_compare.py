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
