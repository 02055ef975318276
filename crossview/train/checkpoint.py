"""Checkpoints: one self-describing dict per file, written atomically, loaded with weights_only.

Layout (docs/architecture.md, "House style" "a checkpoint that is one self-describing dict")::

    {"format": "crossview-checkpoint", "version": 1,
     "model": {"config": model.config, "state": model.state_dict()},
     "optimizer": optimizer.state_dict(),
     "spec": the experiment spec as a JSON-able dict,
     "iteration": the last finished iteration,
     "rng": {"python": random.getstate(), "numpy": legacy np.random state (plain lists),
             "torch": torch.get_rng_state(), "cuda": [one state per device] or None,
             "generators": {name: {"kind": "numpy" | "torch", "state": ...}}},
     "metrics": {...}, "extra": {...}}

Everything in it is a tensor, a Python scalar, a string or a container of those, so
``torch.load(..., weights_only=True)`` reads it: no pickled classes, and loading a checkpoint
never runs code. numpy arrays (e.g. inside an MT19937 state) are stored as tagged plain lists
and numpy scalars as Python ones.
"""
from __future__ import annotations

import dataclasses
import json
import os
import random
import tempfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from crossview.errors import CrossviewError

FORMAT = "crossview-checkpoint"
VERSION = 1
REQUIRED_KEYS = ("format", "version", "model", "optimizer", "spec", "iteration", "rng", "metrics", "extra")
REQUIRED_RNG_KEYS = ("python", "numpy", "torch")
_NDARRAY_TAG = "__ndarray__"


class CheckpointError(CrossviewError):
    """A checkpoint file is unreadable or not a crossview checkpoint; ``key`` names what is wrong."""

    def __init__(self, path: str | Path | None, key: str | None, problem: str):
        self.path = str(path) if path is not None else None
        self.key = key
        self.problem = problem
        where = f"checkpoint {self.path}" if self.path else "checkpoint"
        field = f": key {key!r}" if key else ""
        super().__init__(f"{where}{field}: {problem}")


# --------------------------------------------------------------------------- plain values
def _to_plain(value: Any, key: str, *, arrays_as_tensors: bool = False) -> Any:
    """``value`` made of types that weights_only loading accepts; ``key`` names it in errors.

    numpy scalars become Python scalars. numpy arrays become tagged lists (RNG states, whose
    readers expect arrays back) or, with ``arrays_as_tensors``, tensors (trainer payloads).
    """
    if value is None or isinstance(value, (bool, int, float, str, torch.Tensor)):
        return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        if arrays_as_tensors:
            return torch.from_numpy(np.ascontiguousarray(value))
        return {_NDARRAY_TAG: value.tolist(), "dtype": str(value.dtype)}
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, (str, int)):
                raise CheckpointError(None, key, f"dictionary key {k!r} is not a str or int")
            out[k] = _to_plain(v, f"{key}.{k}", arrays_as_tensors=arrays_as_tensors)
        return out
    if isinstance(value, (list, tuple)):
        items = [_to_plain(v, f"{key}[{i}]", arrays_as_tensors=arrays_as_tensors) for i, v in enumerate(value)]
        return items if isinstance(value, list) else tuple(items)
    raise CheckpointError(None, key, f"cannot store a {type(value).__name__} (use tensors, numbers, strings, "
                                     "lists and dicts)")


def _from_plain(value: Any) -> Any:
    """Undo the tagging of numpy arrays in :func:`_to_plain`."""
    if isinstance(value, dict):
        if set(value) == {_NDARRAY_TAG, "dtype"}:
            return np.asarray(value[_NDARRAY_TAG], dtype=value["dtype"])
        return {k: _from_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        items = [_from_plain(v) for v in value]
        return items if isinstance(value, list) else tuple(items)
    return value


def spec_as_dict(spec: Any) -> dict:
    """A JSON-able dict of ``spec``: a pydantic model, a dataclass or a mapping."""
    if hasattr(spec, "model_dump"):
        data = spec.model_dump(mode="json")
    elif dataclasses.is_dataclass(spec) and not isinstance(spec, type):
        data = dataclasses.asdict(spec)
    elif isinstance(spec, Mapping):
        data = dict(spec)
    else:
        raise CheckpointError(None, "spec", f"expected a pydantic model, dataclass or dict, got {type(spec).__name__}")
    try:
        # Round-trip through JSON: what comes back is exactly what a JSON spec file would hold.
        return json.loads(json.dumps(data))
    except (TypeError, ValueError) as exc:
        raise CheckpointError(None, "spec", f"not JSON-serialisable ({exc})") from None


# --------------------------------------------------------------------------- RNG state
def _generator_state(name: str, generator: np.random.Generator | torch.Generator) -> dict:
    if isinstance(generator, np.random.Generator):
        return {"kind": "numpy", "state": _to_plain(generator.bit_generator.state, f"rng.generators.{name}")}
    if isinstance(generator, torch.Generator):
        return {"kind": "torch", "state": generator.get_state()}
    raise CheckpointError(None, f"rng.generators.{name}",
                          f"expected a numpy Generator or torch Generator, got {type(generator).__name__}")


def capture_rng(generators: Mapping[str, np.random.Generator | torch.Generator] = {}) -> dict:
    """The process-wide random states (python, numpy, torch, cuda) and those of ``generators``."""
    return {
        "python": random.getstate(),
        "numpy": _to_plain(np.random.get_state(), "rng.numpy"),
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
        "generators": {name: _generator_state(name, g) for name, g in generators.items()},
    }


def restore_rng(ckpt: Mapping, generators: Mapping[str, np.random.Generator | torch.Generator] = {}) -> None:
    """Put every random stream back where ``ckpt`` left it; ``generators`` are restored in place.

    Each name in ``generators`` must be in the checkpoint (CheckpointError otherwise); streams
    the checkpoint holds but the caller does not pass are left alone. CUDA states are restored
    when this process sees the same number of devices; a GPU run resumed on CPU has none to set.
    """
    rng = ckpt.get("rng") if isinstance(ckpt, Mapping) else None
    if not isinstance(rng, Mapping):
        raise CheckpointError(None, "rng", "missing")
    for key in REQUIRED_RNG_KEYS:
        if key not in rng:
            raise CheckpointError(None, f"rng.{key}", "missing")
    python_state = rng["python"]
    # random.setstate wants (version, tuple of ints, gauss_next); lists come back from some loaders.
    random.setstate((python_state[0], tuple(python_state[1]), python_state[2]))
    np.random.set_state(tuple(_from_plain(rng["numpy"])))
    torch.set_rng_state(rng["torch"].cpu())
    cuda = rng.get("cuda")
    if cuda is not None and torch.cuda.is_available() and len(cuda) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all([state.cpu() for state in cuda])
    stored = rng.get("generators", {})
    for name, generator in generators.items():
        if name not in stored:
            raise CheckpointError(None, f"rng.generators.{name}",
                                  f"missing (checkpoint has {sorted(stored) or 'no generators'})")
        entry = stored[name]
        if isinstance(generator, np.random.Generator) and entry.get("kind") == "numpy":
            generator.bit_generator.state = _from_plain(entry["state"])
        elif isinstance(generator, torch.Generator) and entry.get("kind") == "torch":
            generator.set_state(entry["state"].cpu())
        else:
            raise CheckpointError(None, f"rng.generators.{name}",
                                  f"stored a {entry.get('kind')} generator, got a {type(generator).__name__}")


# --------------------------------------------------------------------------- save / load
def make_checkpoint(*, model: torch.nn.Module, optimizer: torch.optim.Optimizer, spec: Any, iteration: int,
                    metrics: Mapping | None = None, extra: Mapping | None = None,
                    generators: Mapping[str, np.random.Generator | torch.Generator] = {}) -> dict:
    """The checkpoint dict (see the module docstring) for the current state of a run."""
    config = getattr(model, "config", None)
    if config is None:
        raise CheckpointError(None, "model.config", f"{type(model).__name__} has no .config to rebuild it from")
    if isinstance(iteration, bool) or not isinstance(iteration, (int, np.integer)) or iteration < 0:
        raise CheckpointError(None, "iteration", f"must be a non-negative integer, got {iteration!r}")
    return {
        "format": FORMAT,
        "version": VERSION,
        "model": {"config": _to_plain(dict(config), "model.config"), "state": model.state_dict()},
        "optimizer": optimizer.state_dict(),
        "spec": spec_as_dict(spec),
        "iteration": int(iteration),
        "rng": capture_rng(generators),
        "metrics": _to_plain(dict(metrics or {}), "metrics", arrays_as_tensors=True),
        "extra": _to_plain(dict(extra or {}), "extra", arrays_as_tensors=True),
    }


def save_checkpoint(path: str | Path, *, model: torch.nn.Module, optimizer: torch.optim.Optimizer, spec: Any,
                    iteration: int, metrics: Mapping | None = None, extra: Mapping | None = None,
                    generators: Mapping[str, np.random.Generator | torch.Generator] = {}) -> Path:
    """Write the checkpoint of a run to ``path`` atomically and return the path.

    The dict is written to a temporary file in the same folder, synced, then renamed over
    ``path`` (``os.replace`` is atomic on one file system): a crash mid-save leaves the previous
    checkpoint intact and at most a stray ``.<name>.*.tmp`` file, never a truncated checkpoint.
    """
    path = Path(path)
    ckpt = make_checkpoint(model=model, optimizer=optimizer, spec=spec, iteration=iteration,
                           metrics=metrics, extra=extra, generators=generators)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, temp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            torch.save(ckpt, handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temp_name, path)
    except BaseException:
        Path(temp_name).unlink(missing_ok=True)
        raise
    return path


def load_checkpoint(path: str | Path, map_location: str | torch.device | None = "cpu") -> dict:
    """Read and validate a checkpoint written by :func:`save_checkpoint`.

    Raises FileNotFoundError when ``path`` does not exist and CheckpointError when it is
    truncated, corrupted, of another format or version, or lacks a key (the error names it).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises RuntimeError, UnpicklingError, EOFError, ... on bad bytes
        raise CheckpointError(path, None, f"unreadable, truncated or corrupted ({type(exc).__name__}: {exc})") from None
    if not isinstance(ckpt, dict):
        raise CheckpointError(path, None, f"expected a dict, found a {type(ckpt).__name__}")
    if ckpt.get("format") != FORMAT:
        raise CheckpointError(path, "format", f"expected {FORMAT!r}, found {ckpt.get('format')!r}")
    version = ckpt.get("version")
    if version != VERSION:
        newer = isinstance(version, int) and version > VERSION
        raise CheckpointError(path, "version", f"found {version!r}, this crossview reads version {VERSION}"
                              + (" (written by a newer crossview)" if newer else ""))
    for key in REQUIRED_KEYS:
        if key not in ckpt:
            raise CheckpointError(path, key, "missing")
    for key in ("config", "state"):
        if not isinstance(ckpt["model"], dict) or key not in ckpt["model"]:
            raise CheckpointError(path, f"model.{key}", "missing")
    for key in REQUIRED_RNG_KEYS:
        if not isinstance(ckpt["rng"], dict) or key not in ckpt["rng"]:
            raise CheckpointError(path, f"rng.{key}", "missing")
    return ckpt


# A weights file a user names (a torchvision backbone, a segmentation model): its size is checked
# before anything is read. torchvision's largest DeepLab v3 (ResNet-101) is about 250 MB.
MAX_WEIGHTS_BYTES = 2 * 1024**3


def load_state_dict_file(path: str | Path, map_location: str | torch.device | None = "cpu") -> Any:
    """What a weights file holds, read with ``torch.load(weights_only=True)``: tensors,
    numbers, strings and containers only; a pickle that would build any other object (run
    code) is refused, as is a file over MAX_WEIGHTS_BYTES. The caller checks the shape of what
    comes back (crossview/model/weights.py).

    Raises FileNotFoundError when ``path`` is not a file and CheckpointError (naming the file)
    when it is too large or cannot be read that way.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights file {path} does not exist")
    size = path.stat().st_size
    if size > MAX_WEIGHTS_BYTES:
        raise CheckpointError(path, None, f"{size} bytes, over the {MAX_WEIGHTS_BYTES} bytes a weights file may have")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # UnpicklingError (a pickle with code), RuntimeError, EOFError on bad bytes
        raise CheckpointError(path, None, "not a weights file torch.load(weights_only=True) reads: "
                              f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None

