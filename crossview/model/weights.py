"""Weights read into a model, strictly: every key and shape checked before anything is copied.

Two sources (the hook that calls these is crossview/train/warm_start.py, which reads the files
with ``torch.load(weights_only=True)``, crossview/train/checkpoint.py):

- :func:`load_backbone_weights`: a torchvision file for one of the torchvision-layout models
  (crossview/model/torchvision_layout.py): a classification network's (``resnet50-*.pth``,
  ``mobilenet_v3_large-*.pth``: its backbone is filled, its own classifier (``fc``,
  ``classifier.0/3``) is dropped, the segmentation head starts as it would from scratch), or a
  segmentation model's (``deeplabv3_resnet50_*.pth``: every key, its ``aux_classifier`` dropped).
- :func:`load_model_weights`: a crossview model's own state dict (a checkpoint's
  ``model.state``), for a run that starts from another run.

The rules, the same for both: a key the model has and the file lacks, a key the file has and
the model does not (beyond the named drops above), a shape that differs, or a tensor that is not
finite, is refused naming the key (and both shapes). One exception: the classifier's last layer
(``model.last_layer_keys``), whose shape follows the class count, may differ; it is then
initialised as a fresh model's and the log says so. A batch norm's ``num_batches_tracked`` may be
absent (older torchvision files): it then starts at 0, which nothing in training reads
(momentum is set). Every change from "loaded as is" is one line through ``log``.
"""
from __future__ import annotations

from typing import Callable, Mapping

import torch
from torch import nn

from crossview.errors import CrossviewError

Log = Callable[[str], None]


class WeightsError(CrossviewError):
    """Weights that do not fit the model; the message names the key and the shapes."""


def _shape(tensor: torch.Tensor) -> tuple[int, ...]:
    return tuple(tensor.shape)


def _checked_tensors(state: Mapping) -> dict[str, torch.Tensor]:
    if not isinstance(state, Mapping):
        raise WeightsError(f"expected a state dict (a mapping of names to tensors), found a {type(state).__name__}")
    out = {}
    for key, value in state.items():
        if not isinstance(key, str):
            raise WeightsError(f"key {key!r} is not a string: not a state dict")
        if not isinstance(value, torch.Tensor):
            raise WeightsError(f"key {key!r} holds a {type(value).__name__}, not a tensor: not a state dict")
        out[key] = value
    if not out:
        raise WeightsError("the state dict is empty")
    return out


def _fit(model: nn.Module, given: Mapping[str, torch.Tensor], *, only: str = "", what: str, log: Log,
         file_keys: Mapping[str, str] | None = None) -> None:
    """Copy ``given`` into the keys of ``model`` that start with ``only``, refusing what does not fit.
    ``file_keys`` maps a key of ``given`` to its name in the file, where the two differ."""
    expected = {k: v for k, v in model.state_dict().items() if k.startswith(only)}
    names = dict(file_keys or {})

    def named(key: str) -> str:
        return f"{key!r} (the file's {names[key]!r})" if key in names and names[key] != key else repr(key)

    last_layer = set(getattr(model, "last_layer_keys", ()))
    # Shapes first: a parameter of both whose shape differs says most about what does not fit.
    for key in sorted(set(given) & set(expected)):
        if given[key].shape != expected[key].shape and key not in last_layer:
            raise WeightsError(f"{what}: key {named(key)} has shape {_shape(given[key])}, the model's is "
                               f"{_shape(expected[key])}")
    unexpected = sorted(set(given) - set(expected))
    if unexpected:
        raise WeightsError(f"{what}: key {named(unexpected[0])} is not in the model"
                           + (f" (and {len(unexpected) - 1} more)" if len(unexpected) > 1 else ""))
    missing = sorted(k for k in set(expected) - set(given) if not k.endswith("num_batches_tracked"))
    if missing:
        raise WeightsError(f"{what}: the model's key {missing[0]!r} (shape {_shape(expected[missing[0]])}) is missing"
                           + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
    reinitialise = []
    for key, tensor in given.items():
        want = expected[key]
        if tensor.shape != want.shape:  # the last layer's (the others were refused above)
            reinitialise.append(f"{key} {_shape(tensor)} -> {_shape(want)}")
            continue
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise WeightsError(f"{what}: key {named(key)} holds values that are not finite")
        if tensor.is_floating_point() != want.is_floating_point():
            raise WeightsError(f"{what}: key {named(key)} is {tensor.dtype}, the model's is {want.dtype}")
    if reinitialise and any(k in given and given[k].shape == expected[k].shape for k in last_layer):
        raise WeightsError(f"{what}: the classifier's last layer fits only in part ({', '.join(reinitialise)})")
    with torch.no_grad():
        state = model.state_dict()
        for key, tensor in given.items():
            if not reinitialise or key not in last_layer:
                state[key].copy_(tensor)
    absent = sorted(k for k in set(expected) - set(given))
    if absent:
        log(f"{what}: {len(absent)} batch-norm counters (num_batches_tracked) absent from the file start at 0")
    if reinitialise:
        model.initialise_last_layer()
        log(f"{what}: the classifier's last layer was made for another class count ({'; '.join(reinitialise)}): "
            "initialised here, as a model trained from scratch starts it")


def load_backbone_weights(model: nn.Module, state: Mapping, name: str, *, log: Log) -> None:
    """Fill ``model`` (a torchvision-layout model named ``name``) from a torchvision state dict:
    a classification network's (its backbone) or a segmentation model's (everything)."""
    from crossview.model.torchvision_layout import BACKBONES

    if name not in BACKBONES:
        raise WeightsError(f"model {name!r} takes no torchvision weights (those that do: {', '.join(BACKBONES)})")
    if isinstance(state, Mapping) and state.get("format") == "crossview-checkpoint":
        raise WeightsError("a crossview checkpoint, not a torchvision file: use the spec field 'init'")
    given = _checked_tensors(state)
    layout = BACKBONES[name]
    if any(k.startswith("backbone.") for k in given):
        # A segmentation model's file (deeplabv3_*): our keys are its keys; the auxiliary head
        # (FCNHead on layer3) trains nothing here.
        aux = sorted(k for k in given if k.startswith("aux_classifier."))
        given = {k: v for k, v in given.items() if not k.startswith("aux_classifier.")}
        _fit(model, given, what=f"{name} weights (a segmentation model's)", log=log)
        if aux:
            log(f"{name} weights: the auxiliary classifier ({len(aux)} tensors, aux_classifier.*) is not used: dropped")
        return
    if any(k.startswith(("stages.", "stem.")) for k in given):
        raise WeightsError("a crossview model's weights, not a torchvision file: use the spec field 'init'")
    dropped = [k for k in layout["classifier_keys"] if k in given]
    mapped, file_keys = {}, {}
    for key, tensor in given.items():
        if key in dropped:
            continue
        if not key.startswith(layout["prefix"]):
            raise WeightsError(f"{name} backbone weights ({layout['backbone']}): key {key!r} is not in the model")
        ours = "backbone." + key[len(layout["prefix"]):]
        mapped[ours], file_keys[ours] = tensor, key
    _fit(model, mapped, only="backbone.", what=f"{name} backbone weights ({layout['backbone']})", log=log,
         file_keys=file_keys)
    log(f"{name}: backbone read from a {layout['backbone']} file ({len(mapped)} tensors); the segmentation head "
        "starts from scratch" + (f"; the file's own classifier ({', '.join(dropped)}) is not used: dropped"
                                 if dropped else ""))


def load_model_weights(model: nn.Module, state: Mapping, *, what: str, log: Log) -> None:
    """Fill ``model`` with a crossview model's state dict (every key; see the module docstring)."""
    _fit(model, _checked_tensors(state), what=what, log=log)


__all__ = ["WeightsError", "load_backbone_weights", "load_model_weights"]
