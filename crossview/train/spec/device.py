"""The torch device a spec's ``device`` names: :func:`resolve_device`.

torch is imported inside the function: the server validates specs and must not pay for it.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from crossview.train.spec.errors import SpecError
from crossview.train.spec.model import ExperimentSpec

if TYPE_CHECKING:
    import torch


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
