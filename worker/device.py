"""The device a worker trains on: ``crossview worker --device auto|cpu|cuda|cuda:N``.

Resolved once, at start-up, in the worker's own process, so what it reports when it registers is
what it really trains on: ``auto`` is the first CUDA device this process sees (``cuda:0``) or the
CPU. ``crossview serve --gpus`` pins each local worker to one GPU with ``CUDA_VISIBLE_DEVICES``;
that worker then sees its GPU as ``cuda:0``. A run whose spec says ``device: auto`` (the default)
trains on the worker's device; a spec naming a device keeps it (worker/job.py).
"""
from __future__ import annotations

import os
import platform
import re

# auto, cpu, cuda or cuda:N with N at most 3 digits (a device index, bounded where parsed).
DEVICE = re.compile(r"auto|cpu|cuda|cuda:\d{1,3}")
PINNED = "CUDA_VISIBLE_DEVICES"


class DeviceError(ValueError):
    """A --device this process cannot train on; the message names it and why."""


def _pinned() -> str:
    value = os.environ.get(PINNED)
    return "" if value is None else f"; {PINNED}={value!r}"


def resolve(name: str) -> str:
    """``name`` as the torch device this process trains on (``cpu`` or ``cuda:N``); DeviceError if it cannot."""
    if not DEVICE.fullmatch(name):
        raise DeviceError(f"--device {name[:40]!r}: expected auto, cpu, cuda or cuda:N")
    import torch

    if name == "cpu" or (name == "auto" and not torch.cuda.is_available()):
        return "cpu"
    if not torch.cuda.is_available():
        built = "built without CUDA" if torch.version.cuda is None else f"CUDA {torch.version.cuda}, no GPU visible"
        raise DeviceError(f"--device {name}: CUDA is not available to this process (torch {torch.__version__}, "
                          f"{built}{_pinned()}); use --device cpu or auto")
    index = int(name.partition(":")[2] or 0)
    count = torch.cuda.device_count()
    if index >= count:
        raise DeviceError(f"--device {name}: this process sees {count} CUDA device(s), cuda:0 to cuda:{count - 1}"
                          f"{_pinned()}")
    return f"cuda:{index}"


def describe(device: str) -> str:
    """What the worker registers as its device (at most 100 characters): the resolved device, the
    GPU's name or the CPU's, and CUDA_VISIBLE_DEVICES when it is set (``crossview serve --gpus``)."""
    import torch

    if device.startswith("cuda"):
        detail = torch.cuda.get_device_name(torch.device(device))
    else:
        detail = f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads"
    pinned = os.environ.get(PINNED)
    tail = "" if pinned is None else f", {PINNED}={pinned}"
    head = f"{device} ({detail}"[: max(0, 99 - len(tail))]
    return f"{head}{tail})"[:100]
