"""The experiment spec: every hyperparameter of one run, validated on entry (:class:`ExperimentSpec`).

A spec is a pydantic model (``extra="forbid"``, ``validate_assignment``); it is saved as JSON
or YAML next to the run and inside its checkpoints, so a run is reproducible from its spec and
its rig. docs/spec.md lists every field with its default, the paper's value where the paper
gives one, and why the default differs where it does. The defaults are typed here only: the
command line's help, the API's ``GET /api/spec/schema`` (:func:`spec_json_schema`) and the
browser's launch form read them from this class.

Every validation problem raises :class:`SpecError` whose message names the offending field(s):
``spec field 'lr': Input should be greater than 0``.
"""
from __future__ import annotations

import re
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_core import to_jsonable_python

from crossview.train.spec.cross_supervision import CROSS_SUPERVISION_PRESETS, CrossSupervision
from crossview.train.spec.errors import CrossFieldError, SpecError
from crossview.train.spec.init import TORCHVISION_MODELS, checked_path, parse_init
from crossview.train.spec.migration import reject_old_cross_fields, upgrade_old_cross_fields

DEVICE_PATTERN = re.compile(r"^(auto|cpu|cuda|cuda:\d+)$")
# A bound where the number is parsed: more sources than any rig has cameras leaves nothing out
# that a smaller number would not.
MAX_SOURCES_LEFT_OUT = 1000
# The model names a spec may give (crossview.model.available_models(); tests/crossview/train hold the
# two equal), served in the schema (the model field's examples) for the launch form's choice.
MODELS = ("deeplab", *TORCHVISION_MODELS)


def _none_or_distinct(values: list | None, what: str, *, empty: str = "must not be empty") -> list | None:
    """A list field's rule: None (its default), or a non-empty list of distinct ``what``."""
    if values is None:
        return None
    if not values:
        raise ValueError(empty)
    if len(set(values)) != len(values):
        raise ValueError(f"{what} must be distinct")
    return values


class ExperimentSpec(BaseModel):
    """One training run. See docs/spec.md for every field; paper values are noted inline."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    # --- what to train on -------------------------------------------------------------------
    name: str = Field("run", min_length=1)
    rig: str = Field(..., min_length=1, description="rig folder path (or a server rig id)")
    frames: list[int] | None = Field(None, description="frame indices; None = all frames")
    labeled_cameras: list[str] | None = None
    labeled_count: int | None = Field(None, ge=1)
    label_pool: list[str] | None = Field(None, description="cameras eligible for labels; None = all")

    # --- method and loss weights (paper Eq. final) ------------------------------------------
    method: Literal["no_aug", "prior", "cross"] = "cross"
    lambda_s: float = Field(0.3, ge=0)
    lambda_p: float = Field(0.1, ge=0)
    foreground_weight: float = Field(5.0, gt=0, description="weight of foreground pixels in L_L (paper: 1, plain cross-entropy)")

    # --- model --------------------------------------------------------------------------------
    model: str = Field("deeplab", min_length=1, json_schema_extra={"examples": list(MODELS)})
    preset: Literal["tiny", "small", "paper"] = "small"
    input_size: int = Field(200, ge=32)
    # Where the weights start (docs/training.md "Starting from weights"); null = from scratch.
    init: str | None = Field(None, description="start from a crossview checkpoint's model weights: a file path "
                                               "or 'run:ID' (a run of the service)")
    backbone_weights: str | None = Field(None, description="a local torchvision weights file (a backbone's or a "
                                                           "deeplabv3 model's) for the deeplabv3_* models; never "
                                                           "downloaded",
                                   # the models it fits, served for the launch form (GET /api/spec/schema)
                                   json_schema_extra={"x-models": list(TORCHVISION_MODELS)})

    # --- optimisation -------------------------------------------------------------------------
    iterations: int = Field(2000, gt=0)
    lr: float = Field(1e-3, gt=0)
    lr_schedule: Literal["constant", "cosine", "step"] = "cosine"
    warmup_iterations: int = Field(50, ge=0)
    weight_decay: float = Field(1e-4, ge=0)
    supervised_batch: int = Field(5, ge=1)
    triplet_batch: int = Field(3, ge=1)
    # How L_S is formed: which triplets, how labeled views enter, what bounds an unlabeled target.
    # A preset name ("tuned", the default; "paper") or the three fields (CrossSupervision).
    cross_supervision: CrossSupervision = Field(default_factory=CrossSupervision)

    # --- prior and transfer ---------------------------------------------------------------------
    bootstrap_iterations: int | None = Field(None, gt=0)
    prior_threshold: float = Field(0.5, gt=0, lt=1)
    # direct, not the paper's rectified: both compute the same transfer (docs/transfer.md), and
    # direct plans compose from per-camera-pair pieces, so training pays no geometry per step.
    transfer_method: Literal["rectified", "direct"] = "direct"
    tolerance_px: float = Field(0.0, ge=0)
    # Robust transfer (shape_transfer's robust, docs/transfer.md): every transfer and hull of
    # training leaves out the k most carving sources at each point, as `crossview check --robust
    # K` does. 0 (off) is the exact transfer. A triplet's transfer has 2 sources, so k = 1 leaves
    # each point its larger factor; the prior's hull over many labeled views is where it pays.
    # "views": the per-view rule instead (`crossview check --robust views`): the labeled views
    # whose masks carve the other labeled masks in the training crops are found once, before
    # training (crossview.train.method.flagged_cameras), and carve nothing as sources; every other
    # source carves exactly. Unlabeled views cannot be flagged (no mask to check).
    transfer_robust: int | Literal["views"] = 0
    # The prior's hull (L_P's z_hat and the bootstrap's) on its own rule, for miscalibrated rigs
    # (issue 25 item 2, docs/regimes.md): "auto", the default since the tuning sweep's written
    # rule chose it (candidate P2), takes per frame the fewest k (up to half) at which every
    # labeled mask passes crossview check against the others' hull: the masks measure the
    # calibration, so an exact rig keeps the exact hull (k = 0). "transfer" is transfer_robust's
    # (the prior of before); k leaves out the k most carving sources at each point; "half" leaves
    # out (n - 1) // 2 of a hull's n sources. A stored run keeps its own: the service stores every
    # field of a spec.
    prior_robust: int | Literal["transfer", "half", "auto"] = "auto"
    prior_margin_px: float = Field(0.0, ge=0)
    crop_margin: float = Field(0.1, ge=0)
    # "clipped": the square around the ROI's projection cut to the image, so no input is spent
    # on padding (anisotropic when cut); "square": uncut and zero-padded, as before 2026-12-15.
    crop_mode: Literal["clipped", "square"] = "clipped"
    color_augment: bool = True

    # --- bookkeeping ----------------------------------------------------------------------------
    eval_interval: int = Field(200, gt=0)
    log_interval: int = Field(100, gt=0)
    record_views: int = Field(4, ge=0)
    checkpoint_interval: int = Field(500, gt=0)
    seed: int = 0
    device: str = "auto"
    # Mixed precision for the network's forward pass (crossview/precision.py); the transfer, the
    # bounds and the losses stay float32. Off by default: on a CPU bfloat16 is slower, not faster.
    autocast: bool = False

    def __init__(self, **data: Any):
        # Construction raises SpecError (naming fields), never a bare pydantic ValidationError.
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise SpecError.from_validation_error(exc) from None

    def __setattr__(self, name: str, value: Any) -> None:
        reject_old_cross_fields([name])
        try:
            super().__setattr__(name, value)
        except ValidationError as exc:
            raise SpecError.from_validation_error(exc) from None

    def model_copy(self, *, update: dict[str, Any] | None = None, deep: bool = False) -> "ExperimentSpec":
        # model_copy does not validate: an old field name would be kept as a stray attribute
        # that nothing reads, and the copy would silently train with the default.
        reject_old_cross_fields(update or {})
        return super().model_copy(update=update, deep=deep)

    @model_validator(mode="before")
    @classmethod
    def _old_cross_fields(cls, data: Any) -> Any:
        return upgrade_old_cross_fields(data) if isinstance(data, dict) else data

    @field_validator("cross_supervision", mode="before")
    @classmethod
    def _cross_supervision_preset(cls, value: Any) -> Any:
        if isinstance(value, str):
            if value not in CROSS_SUPERVISION_PRESETS:
                raise ValueError(f"unknown preset {value!r} (presets: {', '.join(CROSS_SUPERVISION_PRESETS)}; "
                                 "or give the fields labeled_per_triplet, labeled_belief, unlabeled_bound)")
            return CROSS_SUPERVISION_PRESETS[value]
        return value

    @field_validator("transfer_robust", mode="before")
    @classmethod
    def _robust_rule(cls, value: Any) -> Any:
        # One message for every bad value (a union's own errors would name its branches).
        if value == "views":
            return value
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SOURCES_LEFT_OUT:
            raise ValueError(f"expected a number of sources 0..{MAX_SOURCES_LEFT_OUT} or 'views', got {value!r}")
        return value

    @field_validator("prior_robust", mode="before")
    @classmethod
    def _prior_robust_rule(cls, value: Any) -> Any:
        if value in ("transfer", "half", "auto"):
            return value
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SOURCES_LEFT_OUT:
            raise ValueError(f"expected 'transfer', 'half', 'auto' or a number of sources 0..{MAX_SOURCES_LEFT_OUT}, "
                             f"got {value!r}")
        return value

    @field_validator("init")
    @classmethod
    def _init_source(cls, value: str | None) -> str | None:
        if value is not None:
            parse_init(value)
        return value

    @field_validator("backbone_weights")
    @classmethod
    def _backbone_file(cls, value: str | None) -> str | None:
        return None if value is None else checked_path(value)

    @model_validator(mode="after")
    def _weights_fit_the_model(self) -> "ExperimentSpec":
        torchvision = self.model in TORCHVISION_MODELS
        if self.backbone_weights is not None and not torchvision:
            raise CrossFieldError(["backbone_weights", "model"], f"torchvision weights fit the models "
                                  f"{', '.join(TORCHVISION_MODELS)}, not {self.model!r}")
        if self.backbone_weights is not None and self.init is not None:
            raise CrossFieldError(["backbone_weights", "init"], "give one: init replaces every weight, the "
                                  "backbone's included")
        if torchvision and self.preset != ExperimentSpec.model_fields["preset"].default:
            raise CrossFieldError(["preset", "model"], f"presets are the 'deeplab' model's; {self.model!r} has one "
                                  "architecture (leave preset out)")
        return self

    @field_validator("frames")
    @classmethod
    def _frames_are_distinct_and_non_negative(cls, frames: list[int] | None) -> list[int] | None:
        if frames is not None and any(f < 0 for f in frames):
            raise ValueError("frame indices must be >= 0")
        return _none_or_distinct(frames, "frame indices", empty="must not be empty (use null for all frames)")

    @field_validator("labeled_cameras", "label_pool")
    @classmethod
    def _camera_lists_are_distinct(cls, names: list[str] | None) -> list[str] | None:
        return _none_or_distinct(names, "camera names")

    @field_validator("device")
    @classmethod
    def _device_pattern(cls, device: str) -> str:
        if not DEVICE_PATTERN.match(device):
            raise ValueError(f"must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {device!r}")
        return device

    @model_validator(mode="after")
    def _labels_are_specified_once(self) -> "ExperimentSpec":
        has_names, has_count = self.labeled_cameras is not None, self.labeled_count is not None
        if has_names == has_count:
            which = "both are set" if has_names else "neither is set"
            raise CrossFieldError(["labeled_cameras", "labeled_count"], f"exactly one must be set ({which})")
        if has_names and self.label_pool is not None:
            outside = [c for c in self.labeled_cameras if c not in self.label_pool]
            if outside:
                raise CrossFieldError(["labeled_cameras", "label_pool"], f"cameras {outside} are not in the label pool")
        if has_count and self.label_pool is not None and self.labeled_count > len(self.label_pool):
            raise CrossFieldError(
                ["labeled_count", "label_pool"],
                f"cannot draw {self.labeled_count} cameras from a pool of {len(self.label_pool)}",
            )
        return self

    @property
    def bootstrap_iterations_resolved(self) -> int:
        """Iterations of the bootstrapping no_aug model: ``bootstrap_iterations`` or iterations // 2."""
        if self.bootstrap_iterations is not None:
            return self.bootstrap_iterations
        return max(1, self.iterations // 2)


def spec_from_dict(data: dict[str, Any]) -> ExperimentSpec:
    """Validate a plain mapping (as read from JSON/YAML or an HTTP body) into a spec."""
    if not isinstance(data, dict):
        raise SpecError(f"spec: expected a mapping of fields, got {type(data).__name__}")
    return ExperimentSpec(**data)


def spec_json_schema() -> dict[str, Any]:
    """ExperimentSpec's JSON Schema (pydantic's, draft 2020-12) with every optional field's
    ``default`` as JSON, ``cross_supervision``'s too (a default factory, which pydantic leaves
    out): defaults, bounds (``minimum``, ``exclusiveMinimum``, ...), choices (``enum``) and
    descriptions, as ``GET /api/spec/schema`` serves them to the launch form."""
    schema = ExperimentSpec.model_json_schema()
    for name, field in ExperimentSpec.model_fields.items():
        if not field.is_required():
            schema["properties"][name]["default"] = to_jsonable_python(field.get_default(call_default_factory=True))
    return schema
