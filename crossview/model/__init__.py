"""Segmentation models: a registry of networks by name (``deeplab`` registered on import)."""
from crossview.model.registry import (
    UnknownModelError,
    available_models,
    build_model,
    build_model_from_config,
    class_outputs,
    register_model,
)
from crossview.model import deeplab as _deeplab  # noqa: F401  (registers "deeplab")
from crossview.model.deeplab import PRESETS, DeepLabV3

__all__ = ["DeepLabV3", "PRESETS", "UnknownModelError", "available_models", "build_model",
           "build_model_from_config", "class_outputs", "register_model"]
