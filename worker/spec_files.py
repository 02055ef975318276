"""The files a claimed run's spec names (``init``, ``backbone_weights``), checked against the
folders the worker's operator allowed (``crossview worker --weights-dir DIR``, repeatable, or
``CROSSVIEW_WORKER_WEIGHTS_DIRS``; docs/security/worker-files.md).

Whoever may launch runs writes the spec, and the worker that claims it would read the file on its
own machine: without this check a spec could make a worker open, or probe for, any path there.
So a path is first normalised as text (``..`` removed, relative to the worker's folder) and
refused when that is outside every allowed folder, without touching the file system; then it is
resolved (symlinks followed, ``os.path.realpath``) and refused again when the real path is
outside. The spec then carries the real path, the one the check passed. No folder is allowed by
default: every file path is refused. ``init: run:ID`` names no file (the server resolves it) and
is always allowed. The refusal is a SpecError naming the field, which fails the run through
RunJob's failure path; it says the path as the spec gave it, never where a symlink points.

``crossview train`` on the user's own machine reads the user's paths as given: that is the
offline runner's (crossview/train/offline.py), which never calls this.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

ENV_VAR = "CROSSVIEW_WORKER_WEIGHTS_DIRS"  # folders separated by os.pathsep, like PATH
FLAG = "--weights-dir"
_ALLOW = f"`crossview worker {FLAG} DIR`"


def resolve_folders(folders: Sequence[str | os.PathLike]) -> tuple[Path, ...]:
    """The allowed folders, resolved; ValueError naming one that is not a folder."""
    resolved = []
    for folder in folders:
        real = Path(os.path.realpath(os.path.expanduser(folder)))
        if not real.is_dir():
            raise ValueError(f"{FLAG} {folder}: not a folder")
        resolved.append(real)
    return tuple(resolved)


def _inside(path: str, folders: Sequence[Path]) -> bool:
    return any(Path(path).is_relative_to(folder) for folder in folders)


def allowed_path(field: str, value: str, folders: Sequence[Path]) -> str:
    """``value`` resolved, when it lies inside one of ``folders``; SpecError naming ``field`` otherwise."""
    from crossview.train.spec import SpecError

    if not folders:
        raise SpecError(f"spec field '{field}': {value!r}: this worker reads no spec files; its operator allows a "
                        f"folder with {_ALLOW} (or {ENV_VAR})", [field])
    refusal = (f"spec field '{field}': {value!r} is outside the folders this worker reads spec files from (its "
               f"operator allows one with {_ALLOW})")
    lexical = os.path.abspath(value)  # text only: nothing outside is stat'ed
    if not _inside(lexical, folders):
        raise SpecError(refusal, [field])
    real = os.path.realpath(value)  # symlinks, and '..' after one, as the OS would follow them
    if not _inside(real, folders):
        raise SpecError(refusal, [field])
    return real


def checked_spec(spec, folders: Sequence[Path]):
    """``spec`` with its file paths resolved inside ``folders`` (SpecError otherwise); ``run:ID`` kept."""
    from crossview.train.spec import parse_init

    update = {}
    if spec.init is not None and parse_init(spec.init).path is not None:
        update["init"] = allowed_path("init", spec.init, folders)
    if spec.backbone_weights is not None:
        update["backbone_weights"] = allowed_path("backbone_weights", spec.backbone_weights, folders)
    return spec.model_copy(update=update) if update else spec


__all__ = ["ENV_VAR", "FLAG", "allowed_path", "checked_spec", "resolve_folders"]
