"""Specs written before cross_supervision (crossview/train/spec/migration.py): the five old L_S
fields load with their old meaning and save in the new form; what cannot load, or an old field
set on an existing spec, fails naming the field and its replacement."""
from __future__ import annotations

from pathlib import Path

import pytest

from crossview.train.spec import CrossSupervision, ExperimentSpec, SpecError, load_spec, save_spec
from tests.crossview.train.specs import make

DATA = Path(__file__).parent / "data"

OLD_DEFAULTS = dict(triplet_min_labeled=1, triplet_labeled_belief="mask", source_push="labeled",
                    unlabeled_bound="soft", unlabeled_target_weight="uniform")
OLD_PAPER = dict(triplet_min_labeled=0, triplet_labeled_belief="prediction", source_push="all",
                 unlabeled_bound="soft", unlabeled_target_weight="uniform")


@pytest.mark.parametrize("old, new", [
    ({}, CrossSupervision()),
    # The old defaults' bound is "soft", the default until 2026-12-19: an old spec keeps it.
    (OLD_DEFAULTS, CrossSupervision(unlabeled_bound="soft")),
    (OLD_PAPER, CrossSupervision.named("paper")),
    ({"unlabeled_bound": "binary"}, CrossSupervision(unlabeled_bound="binary")),
    ({"unlabeled_bound": "binary", "source_push": "labeled"}, CrossSupervision(unlabeled_bound="binary")),
    ({"source_push": "all"}, CrossSupervision(unlabeled_bound="soft_raises_sources")),
    ({"triplet_min_labeled": 2}, CrossSupervision(labeled_per_triplet=2, unlabeled_bound="soft")),
    ({"triplet_labeled_belief": "prediction", "unlabeled_target_weight": "uniform"},
     CrossSupervision(labeled_belief="prediction", unlabeled_bound="soft")),
])
def test_old_cross_fields_load_with_their_old_meaning(old, new):
    """A spec written with the five fields of before cross_supervision means what it meant: each
    old field its value, one left out its old default (the new default too)."""
    spec = make(**old)
    assert spec.cross_supervision == new
    assert set(OLD_DEFAULTS).isdisjoint(spec.model_dump())
    assert ExperimentSpec(**spec.model_dump()) == spec  # and it saves in the new form


@pytest.mark.parametrize("old, fields, named", [
    ({"unlabeled_target_weight": "labeled_sources"}, ["unlabeled_target_weight"], "remove the field"),
    ({"unlabeled_bound": "binary", "source_push": "all"}, ["unlabeled_bound", "source_push"],
     "cross_supervision.unlabeled_bound"),
    ({"triplet_min_labeled": 4}, ["triplet_min_labeled"], "cross_supervision.labeled_per_triplet"),
    ({"triplet_labeled_belief": "label"}, ["triplet_labeled_belief"], "cross_supervision.labeled_belief"),
    ({"source_push": "some"}, ["source_push"], "cross_supervision.unlabeled_bound"),
    ({"source_push": "all", "cross_supervision": "paper"}, ["source_push", "cross_supervision"],
     "give only cross_supervision"),
])
def test_old_cross_fields_that_cannot_load_fail_naming_the_field_and_its_replacement(old, fields, named):
    with pytest.raises(SpecError) as info:
        make(**old)
    assert info.value.fields == fields
    assert all(f"'{field}'" in str(info.value) for field in fields) and named in str(info.value)


def test_binary_unlabeled_bound_needs_source_push_labeled():
    """A binary bound has no gradient: with source_push "all" it would silently act as
    "labeled", so the old combination is rejected, naming both fields; the new choices cannot
    express it."""
    with pytest.raises(SpecError) as caught:
        make(unlabeled_bound="binary", source_push="all")
    assert "unlabeled_bound" in str(caught.value) and "source_push" in str(caught.value)


def test_an_existing_spec_takes_no_old_cross_field():
    """Assignment and model_copy (which does not validate) would keep an old name as a stray
    attribute that nothing reads: both raise, naming the replacement."""
    spec = make()
    with pytest.raises(SpecError, match="'source_push'.*cross_supervision.unlabeled_bound") as info:
        spec.source_push = "all"
    assert info.value.fields == ["source_push"]
    for name in OLD_DEFAULTS:
        with pytest.raises(SpecError, match=f"'{name}'"):
            spec.model_copy(update={name: OLD_DEFAULTS[name]})
    assert spec.cross_supervision == CrossSupervision()


@pytest.mark.parametrize("name, expected", [
    ("spec-before-cross-supervision.json", {"cross_supervision": {"unlabeled_bound": "soft"}}),
    ("spec-before-cross-supervision-binary.yaml", {"lambda_s": 0.6, "cross_supervision": {"unlabeled_bound": "binary"}}),
    ("spec-before-cross-supervision-paper.yaml", {"lambda_s": 1.0, "cross_supervision": "paper"}),
])
def test_spec_files_written_before_cross_supervision_load_unchanged(tmp_path, name, expected):
    """Files saved by crossview before cross_supervision (tests/crossview/train/data/, written by
    its save_spec, every field included) load into the spec they described."""
    path = DATA / name
    assert "source_push" in path.read_text() and "unlabeled_target_weight" in path.read_text()
    spec = load_spec(path)
    assert spec == make(**expected)
    save_spec(spec, tmp_path / name)
    assert "source_push" not in (tmp_path / name).read_text()
    assert load_spec(tmp_path / name) == spec
