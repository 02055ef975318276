"""The model a run starts from: built from its spec, then filled from ``backbone_weights`` or
``init`` when the spec names one (docs/training.md "Starting from weights").

The files are read with ``torch.load(weights_only=True)`` (crossview/train/checkpoint.py) and fitted
strictly (crossview/model/weights.py); every problem is a SpecError naming the field. What was
loaded, dropped or initialised here is logged (``crossview.train`` logger: the worker sends it as
the run's log; where no logging is set up, as in ``crossview train``, it is printed on stderr). Nothing is downloaded.

Only the model's weights come from the file: the optimizer, the schedule, the random streams and
the iteration count start afresh. A resumed run takes everything from its own checkpoint
instead, so these files are not read again.
"""
from __future__ import annotations

import logging
import sys
from typing import Callable, Sequence

from torch import nn

from crossview.model import build_model, class_outputs
from crossview.model.weights import WeightsError, load_backbone_weights, load_model_weights
from crossview.train.checkpoint import CheckpointError, load_checkpoint, load_state_dict_file
from crossview.train.spec import ExperimentSpec, SpecError
from crossview.train.spec.init import parse_init

log = logging.getLogger("crossview.train")


def _say(line: str) -> None:
    """A line of the run's log; on stderr too where no logging is set up (``crossview train``),
    so that what was loaded, dropped or initialised is always said."""
    log.info(line)
    if not log.hasHandlers():
        print(f"crossview: {line}", file=sys.stderr, flush=True)


def build_initial_model(spec: ExperimentSpec, *, resuming: bool = False,
                        note: Callable[[str], None] | None = None, classes: Sequence[str] = ()) -> nn.Module:
    """``spec``'s model with the weights it starts from (on the CPU; the caller moves it).

    Call it where the model was built, after seeding: without ``init`` or ``backbone_weights``
    it draws exactly what ``build_model`` draws, so such a run is unchanged bit for bit.
    ``classes``: the rig's subject classes (K+1 outputs for K >= 2, crossview.model.class_outputs).
    """
    note = note or _say
    model = build_model(spec.model, preset=spec.preset, **class_outputs(classes))
    if resuming:
        return model  # the run's own checkpoint replaces every weight
    if spec.backbone_weights is not None:
        _read_backbone(model, spec, note)
    if spec.init is not None:
        _read_init(model, spec, note)
    return model


def _read_backbone(model: nn.Module, spec: ExperimentSpec, note) -> None:
    path = spec.backbone_weights
    try:
        load_backbone_weights(model, load_state_dict_file(path), spec.model, log=note)
    except FileNotFoundError:
        raise SpecError(f"spec field 'backbone_weights': no file {path!r} on this machine (the weights are read "
                        "from a local file, never downloaded)", ["backbone_weights"]) from None
    except (CheckpointError, WeightsError) as exc:
        raise SpecError(f"spec field 'backbone_weights': {path}: {exc}", ["backbone_weights"]) from None
    note(f"backbone_weights: {path} read into {spec.model}")


def _read_init(model: nn.Module, spec: ExperimentSpec, note) -> None:
    source = parse_init(spec.init)
    if source.run is not None:
        raise SpecError(f"spec field 'init': {spec.init!r} names a run of the service; a worker resolves it to that "
                        "run's checkpoint. Offline, give the checkpoint's file (`crossview pull RUN` writes "
                        "checkpoint.pt)", ["init"])
    try:
        checkpoint = load_checkpoint(source.path)
    except FileNotFoundError:
        raise SpecError(f"spec field 'init': no checkpoint file {source.path!r}", ["init"]) from None
    except CheckpointError as exc:
        raise SpecError(f"spec field 'init': {exc}", ["init"]) from None
    theirs, ours = checkpoint["model"]["config"], getattr(model, "config", {})
    configs = f" (the checkpoint's model: {_describe(theirs)}; this spec's: {_describe(ours)})"
    if not isinstance(theirs, dict) or theirs.get("name") != ours.get("name"):
        raise SpecError(f"spec field 'init': {source.path}: a {_describe(theirs)} model; this spec trains "
                        f"{_describe(ours)} (spec field 'model')", ["init"])
    try:
        load_model_weights(model, checkpoint["model"]["state"], what=f"checkpoint {source.path}", log=note)
    except WeightsError as exc:
        raise SpecError(f"spec field 'init': {exc}{configs if theirs != ours else ''}", ["init"]) from None
    if theirs != ours:
        note(f"init: the checkpoint's model config differs where no weight's shape does{configs}")
    note(f"init: model weights of {source.path} (iteration {checkpoint['iteration']}); optimizer, schedule and "
         "iterations start afresh")


def _describe(config) -> str:
    if not isinstance(config, dict):
        return repr(config)
    kwargs = config.get("kwargs") or {}
    return f"{config.get('name')!r} preset {config.get('preset')!r}" + (f" {kwargs}" if kwargs else "")


__all__ = ["build_initial_model"]
