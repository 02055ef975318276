"""Mixed precision where it is safe: the network under autocast, the geometry and losses in float32.

The spec's ``autocast`` (docs/spec.md) turns it on for training: :func:`network_autocast` wraps
the network's forward passes (float16 on CUDA, whose gradients :func:`grad_scaler` scales so that
small ones do not flush to zero; bfloat16 on the CPU, which needs no scaling), and the logits are
made float32 again before anything else reads them.

What must stay float32 stays float32, explicitly, with :func:`full_precision` (autocast off) and
``.float()`` at the entry of the code that needs it: the shape transfer's plan is a matrix
product of camera geometry (under autocast it would run in half precision, and the transfer
refuses half maps), the bound compares products of beliefs, and a loss's reduction sums tens of
thousands of pixels. The losses (crossview/losses.py) guard themselves; the training loop calls
the transfer outside the autocast region.
"""
from __future__ import annotations

import contextlib
from typing import Iterator

import torch


def autocast_dtype(device: torch.device) -> torch.dtype:
    """float16 on CUDA (tensor cores), bfloat16 elsewhere (the CPU's autocast type)."""
    return torch.float16 if device.type == "cuda" else torch.bfloat16


def network_autocast(device: torch.device, enabled: bool):
    """The region of the network's forward pass: autocast on ``device`` when ``enabled``."""
    return torch.autocast(device_type=device.type, dtype=autocast_dtype(device), enabled=enabled)


def grad_scaler(device: torch.device, enabled: bool) -> torch.amp.GradScaler:
    """A gradient scaler for float16 autocast on CUDA; a no-op scaler otherwise."""
    return torch.amp.GradScaler(device.type, enabled=enabled and autocast_dtype(device) == torch.float16)


@contextlib.contextmanager
def full_precision(*tensors: torch.Tensor) -> Iterator[None]:
    """Autocast off for the block, on the devices of ``tensors`` (and the CPU, always)."""
    types = {"cpu"} | {t.device.type for t in tensors if isinstance(t, torch.Tensor)}
    with contextlib.ExitStack() as stack:
        for device_type in sorted(types):
            stack.enter_context(torch.autocast(device_type=device_type, enabled=False))
        yield


def as_float32(x: torch.Tensor) -> torch.Tensor:
    """Half-precision floats to float32; float32 and float64 as they are (float64 tests stay float64)."""
    return x.float() if x.is_floating_point() and x.dtype not in (torch.float32, torch.float64) else x
