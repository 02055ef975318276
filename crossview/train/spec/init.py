"""Where a run's weights start: the spec fields ``init`` and ``backbone_weights``, parsed here.

Data only (no torch: the server validates specs with this module). The files are read by the
training's hook, crossview/train/warm_start.py, with ``torch.load(weights_only=True)``.

- ``init``: a crossview checkpoint to start from (its model's weights only: the optimizer, the
  schedule and the iteration start afresh). A file path, or ``run:ID``, a run of the service,
  which a worker resolves through the API to that run's latest checkpoint
  (``POST /api/worker/runs/{run}/init``, docs/service.md).
- ``backbone_weights``: a torchvision weights file on the machine that trains (a backbone's,
  ``resnet50-0676ba61.pth``, or a segmentation model's, ``deeplabv3_resnet50_coco-cd0a2569.pth``)
  for the torchvision-layout models (``TORCHVISION_MODELS``). Never downloaded.

A worker reads either file only inside the folders its operator allowed (``crossview worker
--weights-dir``; none by default), checked in worker/spec_files.py before any read;
``crossview train`` reads the user's own paths as given (docs/security/worker-files.md).
"""
from __future__ import annotations

import re
from dataclasses import dataclass

# The models of crossview/model/torchvision_layout.py (tests/crossview/model hold the two lists equal).
TORCHVISION_MODELS = ("deeplabv3_resnet18", "deeplabv3_resnet50", "deeplabv3_mobilenet_v3_large")
MAX_PATH_CHARS = 4096
MAX_RUN_ID = 2**63 - 1  # the store's integer ids
RUN_PREFIX = "run:"
_RUN = re.compile(r"^run:([0-9]{1,19})$")


@dataclass(frozen=True)
class InitSource:
    """What ``init`` names: a run of the service (``run``) or a file (``path``)."""

    run: int | None = None
    path: str | None = None


def checked_path(value: str) -> str:
    """A file path as a spec may name one: non-empty, at most MAX_PATH_CHARS, no control
    characters (a NUL would cut the path short in the OS; a newline would forge log lines)."""
    if not value:
        raise ValueError("must be a non-empty file path")
    if len(value) > MAX_PATH_CHARS:
        raise ValueError(f"a file path of at most {MAX_PATH_CHARS} characters, got {len(value)}")
    if any(ord(ch) < 32 or ord(ch) == 127 for ch in value):
        raise ValueError("a file path without control characters")
    return value


def parse_init(value: str) -> InitSource:
    """``run:ID`` (1 <= ID <= 2**63 - 1) or a file path; ValueError otherwise."""
    if value.startswith(RUN_PREFIX):
        match = _RUN.match(value)
        run = int(match.group(1)) if match else 0
        if not 1 <= run <= MAX_RUN_ID:
            raise ValueError(f"'run:ID' names a run by its id, 1 to {MAX_RUN_ID}, got {value[:40]!r}")
        return InitSource(run=run)
    return InitSource(path=checked_path(value))


__all__ = ["InitSource", "MAX_PATH_CHARS", "RUN_PREFIX", "TORCHVISION_MODELS", "checked_path", "parse_init"]
