"""Segmentation models: a registry of networks by name (``deeplab`` and torchvision's layouts,
``deeplabv3_resnet18``, ``deeplabv3_resnet50``, ``deeplabv3_mobilenet_v3_large``, registered on
import); crossview.model.weights reads weights into them."""
from crossview.model.registry import (
    UnknownModelError,
    available_models,
    build_model,
    build_model_from_config,
    class_outputs,
    register_model,
)
from crossview.model import deeplab as _deeplab  # noqa: F401  (registers "deeplab")
from crossview.model import torchvision_layout as _torchvision_layout  # noqa: F401  (registers deeplabv3_*)
from crossview.model.deeplab import PRESETS, DeepLabV3

__all__ = ["DeepLabV3", "PRESETS", "UnknownModelError", "available_models", "build_model",
           "build_model_from_config", "class_outputs", "register_model"]
