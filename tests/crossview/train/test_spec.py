"""ExperimentSpec validation, its JSON Schema, device resolution, and how L_S is formed
(CrossSupervision). Old spec files: test_spec_migration.py; files: test_spec_files.py; the
labeled-camera draw: test_spec_labels.py."""
from __future__ import annotations

import json
import re
from pathlib import Path

import pydantic
import pytest
import torch

from crossview.train.spec import CrossSupervision, ExperimentSpec, SpecError, resolve_device, spec_json_schema
from tests.crossview.train.specs import make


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

def test_the_json_schema_carries_every_default_bound_and_choice_of_the_model():
    schema = spec_json_schema()
    properties = schema["properties"]
    assert list(properties) == list(ExperimentSpec.model_fields)
    assert schema["required"] == ["rig"]
    defaults = {name: field.get_default(call_default_factory=True)
                for name, field in ExperimentSpec.model_fields.items() if not field.is_required()}
    assert {name: properties[name]["default"] for name in defaults} == \
        pydantic.TypeAdapter(dict).dump_python(defaults, mode="json")
    # cross_supervision's default comes from a factory, which pydantic's own schema leaves out.
    assert "default" not in ExperimentSpec.model_json_schema()["properties"]["cross_supervision"]
    assert properties["cross_supervision"]["default"] == CrossSupervision().model_dump()
    assert properties["preset"]["enum"] == ["tiny", "small", "paper"]
    assert (properties["input_size"]["minimum"], properties["iterations"]["exclusiveMinimum"]) == (32, 0)
    # Fed back, the served defaults (JSON) make the default spec.
    served = {name: properties[name]["default"] for name in defaults}
    assert ExperimentSpec(**{**served, "rig": "rigs/dome", "labeled_count": 2}) == make()


def test_the_json_schema_names_the_models_and_those_backbone_weights_fit():
    from crossview.model import available_models
    from crossview.train.spec import TORCHVISION_MODELS

    properties = spec_json_schema()["properties"]
    # The launch form's model choice: the registry's models, the default first.
    assert sorted(properties["model"]["examples"]) == available_models()
    assert properties["model"]["examples"][0] == properties["model"]["default"] == "deeplab"
    # Where the form offers backbone_weights: the models the spec lets it go with.
    assert properties["backbone_weights"]["x-models"] == list(TORCHVISION_MODELS)
    for model in properties["model"]["examples"]:
        fits = model in properties["backbone_weights"]["x-models"]
        try:
            ExperimentSpec(rig="r", labeled_count=2, model=model, backbone_weights="w.pth")
        except SpecError:
            assert not fits, model
        else:
            assert fits, model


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


def test_cross_supervision_defaults_to_the_tuned_choices_and_names_the_papers():
    assert make().cross_supervision == CrossSupervision() == CrossSupervision.named("tuned")
    # unlabeled_bound soft_raises_sources since 2026-12-19 (issue 11's candidate 2; "soft" before).
    assert CrossSupervision().model_dump() == {"labeled_per_triplet": 1, "labeled_belief": "mask",
                                               "unlabeled_bound": "soft_raises_sources", "forward_labeled": True}
    paper = make(cross_supervision="paper").cross_supervision
    assert paper.model_dump() == {"labeled_per_triplet": 0, "labeled_belief": "prediction",
                                  "unlabeled_bound": "soft_raises_sources", "forward_labeled": True}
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




def test_docs_spec_md_lists_every_field_with_the_models_default():
    """docs/spec.md's tables retype the defaults for readers: each must be the model's, so a
    changed default that the page does not follow fails here."""
    text = (Path(__file__).parents[3] / "docs" / "spec.md").read_text()
    rows = dict(re.findall(r"^\| `(\w+)` \| (\*required\*|`[^`]*`)", text, flags=re.MULTILINE))

    def documented(cell: str):
        if cell in ("*required*", "`tuned`"):  # cross_supervision's default is written as its preset's name
            return cell.strip("`")
        return json.loads(cell.strip("`"))

    for model in (ExperimentSpec, CrossSupervision):
        for name, field in model.model_fields.items():
            expected = "*required*" if field.is_required() else field.get_default(call_default_factory=True)
            if isinstance(expected, CrossSupervision):
                expected = expected.preset_name
            assert documented(rows[name]) == expected, name
