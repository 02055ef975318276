"""Model registry: segmentation networks by name, built from (name, preset, kwargs).

Every model built here carries ``.config = {"name", "preset", "kwargs"}``, enough to rebuild it
with :func:`build_model_from_config`, so a checkpoint holding ``config`` and ``state_dict`` is
self-describing.

A factory is ``factory(preset: str, **kwargs) -> nn.Module`` returning a network that maps
float images in [0, 1], ``(B, 3, H, W)``, to 2-class logits ``(B, 2, H, W)``, or with ``num_classes=K+1`` (a rig of K >= 2 subject
classes, :func:`class_outputs`) to ``(B, K+1, H, W)``, channel 0 the background.
"""
from __future__ import annotations

import copy
from typing import Any, Callable

from torch import nn

from crossview.errors import CrossviewError

ModelFactory = Callable[..., nn.Module]
_FACTORIES: dict[str, ModelFactory] = {}


class UnknownModelError(CrossviewError):
    """No model is registered under the requested name."""


def register_model(name: str) -> Callable[[ModelFactory], ModelFactory]:
    """Decorator: ``@register_model("deeplab")`` registers ``factory(preset, **kwargs)``."""
    if not name or not isinstance(name, str):
        raise ValueError(f"register_model: 'name' must be a non-empty string, got {name!r}")

    def decorate(factory: ModelFactory) -> ModelFactory:
        if name in _FACTORIES and _FACTORIES[name] is not factory:
            raise ValueError(f"register_model: a model named {name!r} is already registered")
        _FACTORIES[name] = factory
        return factory

    return decorate


def available_models() -> list[str]:
    """Registered model names, sorted."""
    return sorted(_FACTORIES)


def build_model(name: str = "deeplab", preset: str = "small", **kwargs: Any) -> nn.Module:
    """Build a fresh (randomly initialised, never pretrained) model and attach its ``config``."""
    if name not in _FACTORIES:
        raise UnknownModelError(f"unknown model {name!r}; available: {', '.join(available_models()) or '(none)'}")
    model = _FACTORIES[name](preset, **kwargs)
    model.config = {"name": name, "preset": preset, "kwargs": copy.deepcopy(kwargs)}
    return model


def build_model_from_config(config: dict[str, Any]) -> nn.Module:
    """Rebuild a model from its ``.config`` (e.g. read back from a checkpoint)."""
    missing = [key for key in ("name", "preset") if key not in config]
    if missing:
        raise ValueError(f"build_model_from_config: 'config' lacks {missing}")
    return build_model(config["name"], config["preset"], **dict(config.get("kwargs") or {}))


def class_outputs(classes) -> dict[str, Any]:
    """The model keywords for a rig's subject classes (``Rig.classes``): none for one class (the
    network and its config exactly as before classes existed), ``num_classes=K+1`` for K >= 2."""
    k = len(classes)
    return {} if k <= 1 else {"num_classes": k + 1}
