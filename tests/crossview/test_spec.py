"""ExperimentSpec validation, file round-trips, labeled-camera draws, device and lr schedule."""
from __future__ import annotations

import json

import pytest
import torch

from crossview.train.schedule import lr_at
from crossview.train.spec import (
    ExperimentSpec,
    SpecError,
    load_spec,
    resolve_device,
    resolve_labeled_cameras,
    save_spec,
    spec_from_dict,
)

CAMERAS = [f"cam{i:02d}" for i in range(10)]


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


# --- lr_at ---------------------------------------------------------------------------------


@pytest.mark.parametrize("schedule", ["constant", "cosine", "step"])
def test_lr_warmup_is_monotone_and_reaches_lr(schedule):
    spec = make(lr=2e-3, warmup_iterations=10, iterations=100, lr_schedule=schedule)
    warm = [lr_at(spec, i) for i in range(0, 11)]
    assert warm[0] == 0.0
    assert all(b > a for a, b in zip(warm, warm[1:]))
    assert warm[-1] == pytest.approx(2e-3)
    after = [lr_at(spec, i) for i in range(11, 101)]
    assert after[0] == pytest.approx(2e-3)  # the first post-warmup step runs at full rate
    assert all(b <= a for a, b in zip(after, after[1:]))
    assert all(lr > 0 for lr in after)  # no step is wasted at rate 0


def test_lr_schedule_endpoints():
    cosine = make(lr=1e-3, warmup_iterations=0, iterations=1000, lr_schedule="cosine")
    assert lr_at(cosine, 1) == pytest.approx(1e-3)
    assert lr_at(cosine, 501) == pytest.approx(0.5e-3)
    assert 0 < lr_at(cosine, 1000) < 1e-8
    constant = make(lr=1e-3, warmup_iterations=5, iterations=50, lr_schedule="constant")
    assert lr_at(constant, 50) == 1e-3
    step = make(lr=1e-3, warmup_iterations=0, iterations=900, lr_schedule="step")
    assert lr_at(step, 600) == pytest.approx(1e-3)
    assert lr_at(step, 601) == pytest.approx(1e-4)
    assert lr_at(step, 900) == pytest.approx(1e-5)
    # Warmup longer than the run still ramps without dividing by zero.
    short = make(lr=1e-3, warmup_iterations=50, iterations=10)
    assert lr_at(short, 10) == pytest.approx(1e-3 * 10 / 50)


def test_lr_at_is_pure_and_checks_iteration():
    spec = make()
    assert lr_at(spec, 123) == lr_at(spec, 123)
    with pytest.raises(ValueError, match="'iteration'"):
        lr_at(spec, -1)
    with pytest.raises(ValueError, match="'iteration'"):
        lr_at(spec, 1.5)
