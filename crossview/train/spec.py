"""The experiment spec: every hyperparameter of one run, validated on entry.

A spec is a pydantic model (``extra="forbid"``, ``validate_assignment``); it is saved as JSON
or YAML next to the run and inside its checkpoints, so a run is reproducible from its spec and
its rig. docs/spec.md lists every field with its default, the paper's value where the paper
gives one, and why the default differs where it does.

Every validation problem raises :class:`SpecError` whose message names the offending field(s):
``spec field 'lr': Input should be greater than 0``.
"""
from __future__ import annotations

import json
import random
import re
from pathlib import Path
from typing import Any, Literal, Sequence

import torch
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from crossview.errors import CrossviewError

DEVICE_PATTERN = re.compile(r"^(auto|cpu|cuda|cuda:\d+)$")


class SpecError(CrossviewError):
    """An experiment spec is invalid. ``fields`` lists the offending field names."""

    def __init__(self, message: str, fields: Sequence[str] = ()):
        self.fields = list(fields)
        super().__init__(message)

    @classmethod
    def from_validation_error(cls, error: ValidationError) -> "SpecError":
        problems, fields = [], []
        for item in error.errors():
            original = (item.get("ctx") or {}).get("error")
            if item["loc"]:
                name = ".".join(str(part) for part in item["loc"])
                # list items (loc ('frames', 2)) are reported under their field.
                fields.append(str(item["loc"][0]))
                problems.append(f"spec field {name!r}: {item['msg']}")
            elif isinstance(original, _CrossFieldError):
                fields.extend(original.fields)
                problems.append(str(original))
            else:
                problems.append(f"spec: {item['msg']}")
        return cls("; ".join(problems), fields)


class _CrossFieldError(ValueError):
    """Raised by model validators: a constraint between fields, naming all of them."""

    def __init__(self, fields: Sequence[str], problem: str):
        self.fields = list(fields)
        names = " and ".join(repr(f) for f in fields)
        super().__init__(f"spec fields {names}: {problem}" if len(fields) > 1 else f"spec field {names}: {problem}")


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
    model: str = Field("deeplab", min_length=1)
    preset: Literal["tiny", "small", "paper"] = "small"
    input_size: int = Field(200, ge=32)

    # --- optimisation -------------------------------------------------------------------------
    iterations: int = Field(2000, gt=0)
    lr: float = Field(1e-3, gt=0)
    lr_schedule: Literal["constant", "cosine", "step"] = "cosine"
    warmup_iterations: int = Field(50, ge=0)
    weight_decay: float = Field(1e-4, ge=0)
    supervised_batch: int = Field(5, ge=1)
    triplet_batch: int = Field(3, ge=1)
    # The next three depart from the paper's reading (any views; predictions; every target
    # raises its sources), chosen on the seed-0 tuning rigs (docs/tuning.md).
    triplet_min_labeled: int = Field(1, ge=0, le=3, description="labeled views per triplet (paper: any)")
    # How a labeled view takes part in L_S: "prediction" (paper: its network belief, like any
    # view) or "mask" (its label: as a source it transfers the exact bound, as a target it
    # pushes its sources up only where the subject truly is).
    triplet_labeled_belief: Literal["prediction", "mask"] = "mask"
    # Which targets' L_S may raise their sources' beliefs: "all" (paper) or "labeled" (only
    # labeled targets; an unlabeled target's L_S then only pushes the target itself down).
    source_push: Literal["all", "labeled"] = "labeled"
    # The bound an unlabeled target's L_S uses: "soft" (paper: the transferred beliefs) or
    # "binary" (the hull of its sources thresholded at prior_threshold, Eq. sfs, as the prior).
    # A soft bound below 1 pushes the target down even inside the true hull, wherever a source is
    # unsure. Needs source_push "labeled": a binary bound carries no gradient to the sources.
    unlabeled_bound: Literal["soft", "binary"] = "soft"
    # How much an unlabeled target's L_S term counts: "uniform" (paper: every term alike) or
    # "labeled_sources" (the share of its two sources that are labeled): a bound from masks is
    # exact on exact calibration, one through a prediction carries that prediction's errors.
    unlabeled_target_weight: Literal["uniform", "labeled_sources"] = "uniform"

    # --- prior and transfer ---------------------------------------------------------------------
    bootstrap_iterations: int | None = Field(None, gt=0)
    prior_threshold: float = Field(0.5, gt=0, lt=1)
    # direct, not the paper's rectified: both compute the same transfer (docs/transfer.md), and
    # direct plans compose from per-camera-pair pieces, so training pays no geometry per step.
    transfer_method: Literal["rectified", "direct"] = "direct"
    tolerance_px: float = Field(0.0, ge=0)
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

    def __init__(self, **data: Any):
        # Construction raises SpecError (naming fields), never a bare pydantic ValidationError.
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise SpecError.from_validation_error(exc) from None

    def __setattr__(self, name: str, value: Any) -> None:
        try:
            super().__setattr__(name, value)
        except ValidationError as exc:
            raise SpecError.from_validation_error(exc) from None

    @field_validator("frames")
    @classmethod
    def _frames_are_distinct_and_non_negative(cls, frames: list[int] | None) -> list[int] | None:
        if frames is None:
            return None
        if not frames:
            raise ValueError("must not be empty (use null for all frames)")
        if any(f < 0 for f in frames):
            raise ValueError("frame indices must be >= 0")
        if len(set(frames)) != len(frames):
            raise ValueError("frame indices must be distinct")
        return frames

    @field_validator("labeled_cameras", "label_pool")
    @classmethod
    def _camera_lists_are_distinct(cls, names: list[str] | None) -> list[str] | None:
        if names is None:
            return None
        if not names:
            raise ValueError("must not be empty")
        if len(set(names)) != len(names):
            raise ValueError("camera names must be distinct")
        return names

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
            raise _CrossFieldError(["labeled_cameras", "labeled_count"], f"exactly one must be set ({which})")
        if has_names and self.label_pool is not None:
            outside = [c for c in self.labeled_cameras if c not in self.label_pool]
            if outside:
                raise _CrossFieldError(["labeled_cameras", "label_pool"], f"cameras {outside} are not in the label pool")
        if has_count and self.label_pool is not None and self.labeled_count > len(self.label_pool):
            raise _CrossFieldError(
                ["labeled_count", "label_pool"],
                f"cannot draw {self.labeled_count} cameras from a pool of {len(self.label_pool)}",
            )
        if self.unlabeled_bound == "binary" and self.source_push != "labeled":
            raise _CrossFieldError(
                ["unlabeled_bound", "source_push"],
                "a binary bound carries no gradient to the sources, so it needs source_push 'labeled'",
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


def load_spec(path: str | Path) -> ExperimentSpec:
    """Read a spec from ``.json``, ``.yaml`` or ``.yml`` (by suffix)."""
    path = Path(path)
    text = path.read_text()  # FileNotFoundError propagates as itself.
    suffix = path.suffix.lower()
    try:
        if suffix == ".json":
            data = json.loads(text)
        elif suffix in (".yaml", ".yml"):
            data = yaml.safe_load(text)
        else:
            raise SpecError(f"spec file {path}: unknown suffix {suffix!r} (use .json, .yaml or .yml)")
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise SpecError(f"spec file {path}: cannot parse: {exc}") from None
    try:
        return spec_from_dict(data)
    except SpecError as exc:
        raise SpecError(f"{path}: {exc}", exc.fields) from None


def save_spec(spec: ExperimentSpec, path: str | Path) -> None:
    """Write ``spec`` as JSON or YAML (by suffix), every field included, in declaration order."""
    path = Path(path)
    data = spec.model_dump(mode="json")
    suffix = path.suffix.lower()
    if suffix == ".json":
        text = json.dumps(data, indent=2) + "\n"
    elif suffix in (".yaml", ".yml"):
        text = yaml.safe_dump(data, sort_keys=False)
    else:
        raise SpecError(f"spec file {path}: unknown suffix {suffix!r} (use .json, .yaml or .yml)")
    path.write_text(text)


def resolve_labeled_cameras(spec: ExperimentSpec, camera_names: Sequence[str]) -> list[str]:
    """The run's labeled cameras, in rig order.

    ``labeled_cameras`` is taken as given (each must be in the rig). ``labeled_count`` draws
    that many cameras from ``label_pool`` (None = every camera) with ``random.Random(seed)``:
    a fixed shuffle of the pool, of which the first ``labeled_count`` are taken, so the draws
    for growing counts at one seed are nested (2 labeled views are a subset of 3), which keeps a
    Table-1 sweep over labeled-view counts a controlled comparison.
    """
    rig = list(camera_names)
    if spec.labeled_cameras is not None:
        unknown = [c for c in spec.labeled_cameras if c not in rig]
        if unknown:
            raise SpecError(f"spec field 'labeled_cameras': cameras {unknown} are not in the rig {rig}", ["labeled_cameras"])
        chosen = set(spec.labeled_cameras)
    else:
        pool = rig if spec.label_pool is None else list(spec.label_pool)
        unknown = [c for c in pool if c not in rig]
        if unknown:
            raise SpecError(f"spec field 'label_pool': cameras {unknown} are not in the rig {rig}", ["label_pool"])
        if spec.labeled_count > len(pool):
            raise SpecError(
                f"spec field 'labeled_count': cannot draw {spec.labeled_count} cameras from a pool of {len(pool)}",
                ["labeled_count"],
            )
        # Shuffle in rig order, so the draw does not depend on how the pool list was written.
        order = [c for c in rig if c in set(pool)]
        random.Random(spec.seed).shuffle(order)
        chosen = set(order[: spec.labeled_count])
    return [c for c in rig if c in chosen]


def resolve_device(spec: ExperimentSpec) -> torch.device:
    """``auto`` = the first CUDA device when one is available, else the CPU."""
    if spec.device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(spec.device)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise SpecError(f"spec field 'device': {spec.device!r} requested but CUDA is not available", ["device"])
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise SpecError(
                f"spec field 'device': {spec.device!r} requested but only {torch.cuda.device_count()} CUDA devices exist",
                ["device"],
            )
    return device
