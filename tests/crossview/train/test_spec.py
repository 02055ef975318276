"""ExperimentSpec validation, file round-trips, labeled-camera draws, device, and how L_S is formed
(CrossSupervision), old spec files included."""
from __future__ import annotations

import json
import re
from pathlib import Path

import pydantic
import pytest
import torch

from crossview.train.spec import (
    CrossSupervision,
    ExperimentSpec,
    SpecError,
    load_spec,
    resolve_device,
    resolve_labeled_cameras,
    save_spec,
    spec_from_dict,
)

CAMERAS = [f"cam{i:02d}" for i in range(10)]
DATA = Path(__file__).parent / "data"


def make(**fields) -> ExperimentSpec:
    fields.setdefault("rig", "rigs/dome")
    if "labeled_cameras" not in fields:
        fields.setdefault("labeled_count", 2)
    return ExperimentSpec(**fields)


def test_defaults_follow_the_paper_where_it_gives_values():
    spec = make()
    assert spec.name == "run"
    assert spec.method == "cross"
    assert spec.frames is None and spec.label_pool is None
    assert (spec.input_size, spec.supervised_batch, spec.triplet_batch) == (200, 5, 3)  # paper
    assert spec.prior_threshold == 0.5  # paper
    assert spec.preset == "small" and spec.model == "deeplab"
    assert spec.lr == 1e-3 and spec.lr_schedule == "cosine" and spec.iterations == 2000
    assert spec.device == "auto" and spec.transfer_method == "direct"  # same transfer as rectified, cheaper plans
    assert spec.lambda_s >= 0 and spec.lambda_p >= 0
    assert spec.bootstrap_iterations is None and spec.bootstrap_iterations_resolved == 1000
    assert make(bootstrap_iterations=7).bootstrap_iterations_resolved == 7


@pytest.mark.parametrize(
    "field, value",
    [
        ("lr", -1e-3),
        ("lr", 0.0),
        ("method", "semi"),
        ("device", "gpu"),
        ("device", "cuda:x"),
        ("preset", "huge"),
        ("input_size", 16),
        ("iterations", 0),
        ("lambda_s", -0.1),
        ("lambda_p", -1.0),
        ("tolerance_px", -0.5),
        ("prior_margin_px", -1.0),
        ("prior_threshold", 1.0),
        ("frames", []),
        ("frames", [0, 0]),
        ("labeled_cameras", ["a", "a"]),
        ("labeled_count", 0),
        ("weight_decay", -1.0),
        ("lr_schedule", "linear"),
        ("transfer_method", "fast"),
    ],
)
def test_bad_field_rejected_naming_it(field, value):
    fields = {field: value}
    if field == "labeled_cameras":
        fields["labeled_count"] = None
    with pytest.raises(SpecError, match=f"'{field}'") as info:
        make(**fields)
    assert field in info.value.fields
    assert isinstance(info.value, ValueError)


def test_message_format_names_field_and_problem():
    with pytest.raises(SpecError) as info:
        make(lr=-1)
    assert str(info.value) == "spec field 'lr': Input should be greater than 0"


def test_unknown_field_rejected_naming_it():
    with pytest.raises(SpecError, match="'learning_rate'"):
        make(learning_rate=0.1)


def test_rig_is_required():
    with pytest.raises(SpecError, match="'rig'"):
        ExperimentSpec(labeled_count=2)


@pytest.mark.parametrize("fields", [{"labeled_cameras": ["cam00"], "labeled_count": 1}, {"labeled_count": None}])
def test_exactly_one_of_labeled_cameras_and_count(fields):
    with pytest.raises(SpecError, match="'labeled_cameras' and 'labeled_count'") as info:
        make(**fields)
    assert set(info.value.fields) == {"labeled_cameras", "labeled_count"}


def test_labeled_cameras_must_lie_in_the_pool():
    with pytest.raises(SpecError, match="'label_pool'"):
        make(labeled_cameras=["cam00", "cam05"], label_pool=["cam00", "cam01"])
    with pytest.raises(SpecError, match="'labeled_count'"):
        make(labeled_count=3, label_pool=["cam00", "cam01"])


def test_assignment_is_validated():
    spec = make()
    spec.lr = 0.5
    assert spec.lr == 0.5
    with pytest.raises(SpecError, match="'lr'"):
        spec.lr = -1.0
    with pytest.raises(SpecError, match="'device'"):
        spec.device = "tpu"


@pytest.mark.parametrize("suffix", [".json", ".yaml", ".yml"])
def test_file_round_trip(tmp_path, suffix):
    spec = make(name="monkey-2", frames=[0, 3, 5], labeled_cameras=["cam01", "cam04"], lr=3e-4,
                method="prior", lambda_p=0.25, device="cpu")
    path = tmp_path / f"spec{suffix}"
    save_spec(spec, path)
    assert load_spec(path) == spec


def test_load_reports_file_and_field(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"rig": "r", "labeled_count": 2, "lr": -1}))
    with pytest.raises(SpecError, match=r"bad\.json.*'lr'"):
        load_spec(path)
    (tmp_path / "s.toml").write_text("")
    with pytest.raises(SpecError, match="suffix"):
        load_spec(tmp_path / "s.toml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(SpecError, match="mapping"):
        load_spec(tmp_path / "list.yaml")
    (tmp_path / "broken.yaml").write_text("rig: [unclosed\n")
    with pytest.raises(SpecError, match="parse"):
        load_spec(tmp_path / "broken.yaml")
    with pytest.raises(FileNotFoundError):
        load_spec(tmp_path / "missing.json")
    with pytest.raises(SpecError):
        spec_from_dict(["not", "a", "dict"])


# --- resolve_labeled_cameras ---------------------------------------------------------------


def test_named_cameras_resolve_in_rig_order():
    spec = make(labeled_cameras=["cam07", "cam02"])
    assert resolve_labeled_cameras(spec, CAMERAS) == ["cam02", "cam07"]


def test_draw_is_deterministic_by_seed_and_respects_pool():
    pool = CAMERAS[:5]
    a = resolve_labeled_cameras(make(labeled_count=3, label_pool=pool, seed=4), CAMERAS)
    b = resolve_labeled_cameras(make(labeled_count=3, label_pool=list(reversed(pool)), seed=4), CAMERAS)
    assert a == b  # same seed, same pool (whatever its order): same draw
    assert len(a) == 3 and set(a) <= set(pool)
    draws = {tuple(resolve_labeled_cameras(make(labeled_count=3, seed=s), CAMERAS)) for s in range(20)}
    assert len(draws) > 5  # the seed matters
    all_cameras = resolve_labeled_cameras(make(labeled_count=len(CAMERAS)), CAMERAS)
    assert all_cameras == CAMERAS


def test_draws_for_growing_counts_are_nested():
    previous: set[str] = set()
    for count in range(1, 6):
        drawn = set(resolve_labeled_cameras(make(labeled_count=count, label_pool=CAMERAS[:5], seed=9), CAMERAS))
        assert len(drawn) == count and previous <= drawn
        previous = drawn


def test_resolve_errors_name_the_field():
    with pytest.raises(SpecError, match="'labeled_cameras'.*cam99"):
        resolve_labeled_cameras(make(labeled_cameras=["cam00", "cam99"]), CAMERAS)
    with pytest.raises(SpecError, match="'label_pool'.*cam42"):
        resolve_labeled_cameras(make(labeled_count=1, label_pool=["cam00", "cam42"]), CAMERAS)
    with pytest.raises(SpecError, match="'labeled_count'"):
        resolve_labeled_cameras(make(labeled_count=4), CAMERAS[:3])


# --- resolve_device ------------------------------------------------------------------------


def test_resolve_device():
    assert resolve_device(make(device="cpu")) == torch.device("cpu")
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device(make()).type == expected
    if not torch.cuda.is_available():
        with pytest.raises(SpecError, match="'device'"):
            resolve_device(make(device="cuda:0"))
    else:
        with pytest.raises(SpecError, match="'device'"):
            resolve_device(make(device=f"cuda:{torch.cuda.device_count()}"))


# --- cross_supervision: how L_S is formed ----------------------------------------------------

OLD_DEFAULTS = dict(triplet_min_labeled=1, triplet_labeled_belief="mask", source_push="labeled",
                    unlabeled_bound="soft", unlabeled_target_weight="uniform")
OLD_PAPER = dict(triplet_min_labeled=0, triplet_labeled_belief="prediction", source_push="all",
                 unlabeled_bound="soft", unlabeled_target_weight="uniform")


def test_cross_supervision_defaults_to_the_tuned_choices_and_names_the_papers():
    assert make().cross_supervision == CrossSupervision() == CrossSupervision.named("tuned")
    # unlabeled_bound soft_raises_sources since 2026-12-19 (issue 11's candidate 2; "soft" before).
    assert CrossSupervision().model_dump() == {"labeled_per_triplet": 1, "labeled_belief": "mask",
                                               "unlabeled_bound": "soft_raises_sources"}
    paper = make(cross_supervision="paper").cross_supervision
    assert paper.model_dump() == {"labeled_per_triplet": 0, "labeled_belief": "prediction",
                                  "unlabeled_bound": "soft_raises_sources"}
    assert (paper.preset_name, CrossSupervision().preset_name, CrossSupervision(labeled_per_triplet=2).preset_name) == \
        ("paper", "tuned", None)
    assert make(cross_supervision={"unlabeled_bound": "binary"}).cross_supervision == \
        CrossSupervision(labeled_per_triplet=1, labeled_belief="mask", unlabeled_bound="binary")


@pytest.mark.parametrize("value, named", [
    ("bogus", "unknown preset 'bogus'"),
    ({"unlabeled_bound": "hard"}, "'cross_supervision.unlabeled_bound'"),
    ({"labeled_per_triplet": 4}, "'cross_supervision.labeled_per_triplet'"),
    ({"source_push": "all"}, "'cross_supervision.source_push'"),
])
def test_cross_supervision_has_closed_choices_named_on_error(value, named):
    with pytest.raises(SpecError, match=re.escape(named)) as info:
        make(cross_supervision=value)
    assert info.value.fields == ["cross_supervision"]


def test_cross_supervision_is_frozen_and_its_assignment_validated():
    spec = make()
    with pytest.raises(pydantic.ValidationError, match="frozen"):
        spec.cross_supervision.unlabeled_bound = "binary"
    spec.cross_supervision = "paper"
    assert spec.cross_supervision.preset_name == "paper"
    with pytest.raises(SpecError, match="'cross_supervision.labeled_belief'"):
        spec.cross_supervision = {"labeled_belief": "guess"}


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
