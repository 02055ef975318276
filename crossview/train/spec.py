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
from typing import TYPE_CHECKING, Any, Literal, Sequence

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from crossview.errors import CrossviewError

if TYPE_CHECKING:  # the server validates specs and must not pay for torch; resolve_device imports it
    import torch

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


class CrossSupervision(BaseModel):
    """How the cross-view term L_S is formed (paper Eq. for L_S; docs/spec.md, docs/tuning.md).

    Three choices, each a closed set, so that no combination is invalid:

    - ``labeled_per_triplet``: how many views of each triplet are drawn from the frame's labeled
      cameras, 0-3 (paper: 0, any views). A labeled view gives its unlabeled partners the lower
      bound of the paper's degenerate-case analysis.
    - ``labeled_belief``: how a labeled view of a triplet enters L_S: ``"prediction"`` (paper:
      the network's belief, as any view's) or ``"mask"`` (its label: as a source it transfers the
      exact bound, as a target it raises its sources only where the subject truly is).
    - ``unlabeled_bound``: the bound an unlabeled target is compared with, and whether that
      target may raise its sources through it (labeled targets always do):
      ``"soft_raises_sources"`` (paper: the transferred beliefs, gradients reach the sources),
      ``"soft"`` (the transferred beliefs, held fixed: the target's own, possibly wrong,
      foreground cannot pull its sources up) or ``"binary"`` (the hull of its sources
      thresholded at ``prior_threshold``, Eq. sfs, as the prior; a constant).

    Named presets: ``"tuned"`` (the defaults, chosen on the tuning rigs) and ``"paper"`` (the
    paper's reading). A spec field of this type accepts a preset's name.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    labeled_per_triplet: int = Field(1, ge=0, le=3)
    labeled_belief: Literal["prediction", "mask"] = "mask"
    # soft_raises_sources since 2026-12-19 ("soft" before): chosen on issue 11's tuning rigs, where
    # a held-fixed bound let L_S carve the subject away through the network's own beliefs
    # (docs/regime-results.md, "Candidate 2").
    unlabeled_bound: Literal["soft_raises_sources", "soft", "binary"] = "soft_raises_sources"

    @classmethod
    def named(cls, preset: str) -> "CrossSupervision":
        """The preset ``"tuned"`` or ``"paper"``."""
        if preset not in CROSS_SUPERVISION_PRESETS:
            raise SpecError(f"cross_supervision: unknown preset {preset!r} (presets: "
                            f"{', '.join(CROSS_SUPERVISION_PRESETS)})", ["cross_supervision"])
        return cls(**CROSS_SUPERVISION_PRESETS[preset])

    @property
    def preset_name(self) -> str | None:
        """The name of the preset these choices are, or None."""
        return next((name for name, fields in CROSS_SUPERVISION_PRESETS.items() if self == CrossSupervision(**fields)),
                    None)


CROSS_SUPERVISION_PRESETS: dict[str, dict[str, Any]] = {
    "tuned": {},  # the defaults (docs/tuning.md, "How labeled views and gradients enter L_S")
    "paper": {"labeled_per_triplet": 0, "labeled_belief": "prediction", "unlabeled_bound": "soft_raises_sources"},
}

# Spec fields of crossview before CrossSupervision, each now one part of it (or gone). A spec
# that uses them loads as before (_upgrade_old_cross_fields), so old spec files, the specs
# stored in checkpoints and finished runs' spec.json keep their meaning.
OLD_CROSS_FIELDS = {
    "triplet_min_labeled": "cross_supervision.labeled_per_triplet",
    "triplet_labeled_belief": "cross_supervision.labeled_belief",
    "source_push": "cross_supervision.unlabeled_bound",
    "unlabeled_bound": "cross_supervision.unlabeled_bound",
    "unlabeled_target_weight": None,  # measured and rejected (docs/tuning.md): every term counts alike
}


def _reject_old_cross_fields(names) -> None:
    """Setting an old field on a spec that exists (assignment, model_copy) is an error naming
    its replacement; only a new spec (a file, a dict) is upgraded."""
    old = [name for name in names if name in OLD_CROSS_FIELDS]
    if old:
        name = old[0]
        replacement = OLD_CROSS_FIELDS[name]
        raise SpecError(f"spec field {name!r}: no longer a field; " + (
            f"use {replacement} (set spec.cross_supervision to a preset name, the three fields or a "
            "CrossSupervision)" if replacement else
            "measured and rejected (docs/tuning.md): every L_S term counts alike"), [name])


# (source_push, unlabeled_bound) of the old fields -> CrossSupervision.unlabeled_bound.
_OLD_BOUNDS = {("all", "soft"): "soft_raises_sources", ("labeled", "soft"): "soft", ("labeled", "binary"): "binary"}
_OLD_VALUES = {"source_push": ("all", "labeled"), "unlabeled_bound": ("soft", "binary"),
               "triplet_labeled_belief": ("prediction", "mask")}


def _upgrade_old_cross_fields(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` with the old L_S fields (OLD_CROSS_FIELDS) folded into ``cross_supervision``.

    Each old field keeps its old meaning, and one left out its old default, so an old spec trains
    exactly as it did: its bound is always given explicitly (the old default, source_push
    ``labeled`` with a soft bound, is ``"soft"``, no longer the default), the other two old
    defaults are still the new ones. What cannot be expressed any more, or was invalid
    before, raises naming the old field and what replaces it.
    """
    old = {name: data[name] for name in OLD_CROSS_FIELDS if name in data}
    if not old:
        return data
    if "cross_supervision" in data:
        raise _CrossFieldError([*old, "cross_supervision"],
                               f"{', '.join(old)} {'is' if len(old) == 1 else 'are'} now part of cross_supervision; "
                               "give only cross_supervision")
    weight = old.get("unlabeled_target_weight", "uniform")
    if weight != "uniform":
        raise _CrossFieldError(["unlabeled_target_weight"],
                               f"{weight!r} was measured and rejected (docs/tuning.md) and is no longer available; "
                               "every L_S term counts alike, as 'uniform' did: remove the field")
    for name, allowed in _OLD_VALUES.items():
        if name in old and old[name] not in allowed:
            raise _CrossFieldError([name], f"expected one of {', '.join(map(repr, allowed))}, got {old[name]!r} "
                                           f"(the field is now {OLD_CROSS_FIELDS[name]})")
    push, bound = old.get("source_push", "labeled"), old.get("unlabeled_bound", "soft")
    if (push, bound) == ("all", "binary"):
        raise _CrossFieldError(["unlabeled_bound", "source_push"],
                               "a binary bound carries no gradient to the sources, so it needs source_push 'labeled' "
                               "(both are now cross_supervision.unlabeled_bound: 'soft_raises_sources', 'soft' or "
                               "'binary')")
    upgraded: dict[str, Any] = {"unlabeled_bound": _OLD_BOUNDS[(push, bound)]}
    if "triplet_labeled_belief" in old:
        upgraded["labeled_belief"] = old["triplet_labeled_belief"]
    if "triplet_min_labeled" in old:
        upgraded["labeled_per_triplet"] = old["triplet_min_labeled"]
        try:
            CrossSupervision(**upgraded)
        except ValidationError as exc:
            problem = "; ".join(item["msg"] for item in exc.errors())
            raise _CrossFieldError(["triplet_min_labeled"],
                                   f"{problem} (the field is now {OLD_CROSS_FIELDS['triplet_min_labeled']})") from None
    rest = {k: v for k, v in data.items() if k not in old}
    return {**rest, "cross_supervision": upgraded}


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
        _reject_old_cross_fields([name])
        try:
            super().__setattr__(name, value)
        except ValidationError as exc:
            raise SpecError.from_validation_error(exc) from None

    def model_copy(self, *, update: dict[str, Any] | None = None, deep: bool = False) -> "ExperimentSpec":
        # model_copy does not validate: an old field name would be kept as a stray attribute
        # that nothing reads, and the copy would silently train with the default.
        _reject_old_cross_fields(update or {})
        return super().model_copy(update=update, deep=deep)

    @model_validator(mode="before")
    @classmethod
    def _old_cross_fields(cls, data: Any) -> Any:
        return _upgrade_old_cross_fields(data) if isinstance(data, dict) else data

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
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"expected a number of sources >= 0 or 'views', got {value!r}")
        return value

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
    import torch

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
