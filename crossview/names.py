"""Names are identifiers, never paths (issue 20; docs/security/names.md).

One rule for every name that crossview turns into a folder, a file, a URL or a key: cameras,
rigs, workers, and each part of a metric name. A name matches :data:`NAME_PATTERN`,

    ^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$      (ASCII only; the whole string, no trailing newline)

and holds no ``..``. So it has no ``/``, ``\\``, NUL, control character, space or non-ASCII
letter, is never ``.`` or ``..`` nor starts with a dot (no hidden files), and is at most
:data:`MAX_NAME_LENGTH` (100) characters (the store's name columns). Names real rigs use pass:
``cam00`` (synthetic), ``dinoSR0012`` (Middlebury), ``00_01`` (Panoptic), ``IMG_0001`` (COLMAP
image names and nerfstudio file names without their extension).

A frame is an integer from 0 to :data:`MAX_FRAME` (2**31 - 1, the store's integer columns),
named in files by :func:`frame_name` (six digits at least, ``000012``) and read back by
:func:`parse_frame_name` (ASCII digits only, at most ten).

A metric name is names joined by ``/`` (``loss/total``, ``metric/iou``: rerun entity paths), at
most 100 characters.

Where a name meets a file system, :func:`path_under` joins the parts under a root and refuses
any path that would resolve outside it (``..``, an absolute part, a symbolic link out): the
defence in depth behind the rule.
"""
from __future__ import annotations

import functools

import re
from pathlib import Path, PurePosixPath

from crossview.errors import CrossviewError

MAX_NAME_LENGTH = 100
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$"
NAME_RULE = ("a name is 1 to 100 letters, digits, '.', '_' or '-', starts with a letter or digit and has no '..'")
MAX_FRAME = 2**31 - 1
FRAME_DIGITS = 6
MAX_FRAME_DIGITS = len(str(MAX_FRAME))
MAX_METRIC_NAME_LENGTH = 100
METRIC_RULE = "a metric name is names joined by '/', at most 100 characters"

_ALLOWED = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789._-")
_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}", re.ASCII)


class InvalidName(CrossviewError):
    """A name that is not one, a frame out of range, or a path that leaves its root."""


def shown(value: str) -> str:
    """``value`` as messages show it: whole, or its first 32 characters when it is over 64."""
    return value if len(value) <= 64 else value[:32] + "..."


def name_problem(value: object) -> str | None:
    """Why ``value`` is not a name (``"it contains '/'"``), or None when it is one."""
    if not isinstance(value, str):
        return f"it is not a string but {type(value).__name__}"
    if not value:
        return "it is empty"
    if len(value) > MAX_NAME_LENGTH:
        return f"it is {len(value)} characters long"
    bad = next((c for c in value if c not in _ALLOWED), None)
    if bad is not None:
        return f"it contains {bad!r}"
    if not value[0].isalnum():
        return f"it starts with {value[0]!r}"
    if ".." in value:
        return "it contains '..'"
    assert _NAME_RE.fullmatch(value), value  # the pattern and the checks above say the same
    return None


def is_name(value: object) -> bool:
    return name_problem(value) is None


def name_error(value: object) -> str | None:
    """``"'x/y' is not a name (it contains '/'); a name is ..."``, or None for a name."""
    problem = name_problem(value)
    if problem is None:
        return None
    label = repr(shown(value)) if isinstance(value, str) else repr(value)
    return f"{label} is not a name ({problem}); {NAME_RULE}"


def check_name(value: object, what: str) -> str:
    """``value`` when it is a name; else :class:`InvalidName` ``"<what>: '...' is not a name (...)"``."""
    error = name_error(value)
    if error is not None:
        raise InvalidName(f"{what}: {error}")
    return value  # type: ignore[return-value]


def name_from(text: str, fallback: str = "rig") -> str:
    """A name made from free text (a folder or file name that names a rig): every run of other
    characters becomes '-', dots that would make '..' or lead the name go, cut to 100 characters;
    ``fallback`` when nothing is left. Only for names crossview chooses, never to accept input."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "-", str(text), flags=re.ASCII)
    name = re.sub(r"\.{2,}", ".", name)
    name = name.lstrip("._-")[:MAX_NAME_LENGTH].rstrip("._-")
    return name if is_name(name) else fallback


# ------------------------------------------------------------------------------ metrics
def metric_name_error(value: object) -> str | None:
    """Why ``value`` is not a metric name (names joined by '/'), or None."""
    if not isinstance(value, str):
        return f"{value!r} is not a metric name: it is not a string; {METRIC_RULE}"
    if len(value) > MAX_METRIC_NAME_LENGTH:
        return f"{shown(value)!r} is not a metric name: it is {len(value)} characters long; {METRIC_RULE}"
    for part in value.split("/"):
        problem = name_problem(part)
        if problem is not None:
            return (f"{shown(value)!r} is not a metric name: {shown(part)!r} is not a name ({problem}); "
                    f"{METRIC_RULE}; {NAME_RULE}")
    return None


def check_metric_name(value: object, what: str) -> str:
    error = metric_name_error(value)
    if error is not None:
        raise InvalidName(f"{what}: {error}")
    return value  # type: ignore[return-value]


# ------------------------------------------------------------------------------ frames
def frame_error(value: object) -> str | None:
    """Why ``value`` is not a frame index (an integer from 0 to MAX_FRAME), or None."""
    if isinstance(value, bool) or not isinstance(value, int):
        try:
            import numpy as np
            if isinstance(value, np.integer):
                return frame_error(int(value))
        except ImportError:  # pragma: no cover
            pass
        return f"a frame index is an integer, got {value!r}"
    if value < 0:
        return f"a frame index is >= 0, got {value}"
    if value > MAX_FRAME:  # str() of a 5,000-digit int raises: name the size of one that long
        shown_value = str(value) if value.bit_length() <= 256 else f"a {value.bit_length()}-bit integer"
        return f"a frame index is <= {MAX_FRAME}, got {shown_value}"
    return None


def check_frame(value: object, what: str) -> int:
    error = frame_error(value)
    if error is not None:
        raise InvalidName(f"{what}: {error}")
    return int(value)  # type: ignore[arg-type]


def frame_name(frame: int) -> str:
    """A frame's file stem in a rig folder: zero-padded to six digits (``000012``)."""
    return f"{check_frame(frame, 'frame'):0{FRAME_DIGITS}d}"


def parse_frame_name(stem: str) -> int | None:
    """The frame a file stem names (``000012`` -> 12): 1 to 10 ASCII digits, at most MAX_FRAME;
    None for anything else (``12a``, unicode digits, 5,000 digits)."""
    if not isinstance(stem, str) or not 1 <= len(stem) <= MAX_FRAME_DIGITS or not stem.isascii() \
            or not stem.isdigit():
        return None
    frame = int(stem)
    return frame if frame <= MAX_FRAME else None


FRAME_NAME_RULE = f"1 to {MAX_FRAME_DIGITS} digits, at most {MAX_FRAME}"


# ------------------------------------------------------------------------------ paths
def path_under(root: str | Path, *parts: str) -> Path:
    """``root / part / ...``, refused (:class:`InvalidName`) unless it stays under ``root``.

    Each part is a relative POSIX path (``masks/cam00/000000.png`` or single names); a part
    that is absolute, holds ``..``, a backslash or NUL, or an empty path is refused, and so is
    a result that resolves (following symbolic links that exist) outside ``root`` or to
    ``root`` itself. Returns the joined path as given (not resolved).
    """
    relative = PurePosixPath()
    for part in parts:
        if not isinstance(part, str) or "\x00" in part or "\\" in part:
            raise InvalidName(f"path {part!r} under {root}: not a relative path")
        piece = PurePosixPath(part)
        if piece.is_absolute() or ".." in piece.parts:
            raise InvalidName(f"path {part!r} under {root}: leaves the folder")
        relative = relative / piece
    if not relative.parts:
        raise InvalidName(f"path under {root}: empty")
    root = Path(root)
    target = root.joinpath(*relative.parts)
    base = root.resolve()
    resolved = target.resolve()
    if resolved == base or not resolved.is_relative_to(base):
        raise InvalidName(f"path {relative.as_posix()!r} under {root}: resolves to {resolved}, outside the folder")
    return target


# The validators below run once per name in a request body: a worker's metrics batch carries
# 1,000 points that name the same five series, and the check cost ~3 us a point (a third of the
# batch's parsing; benchmarks/service.py). The verdicts of the last 4,096 distinct strings are
# kept (bounded: a body of new names only evicts older ones).
@functools.lru_cache(maxsize=4096)
def _name_verdict(value: str) -> str | None:
    return name_error(value)


@functools.lru_cache(maxsize=4096)
def _metric_name_verdict(value: str) -> str | None:
    return metric_name_error(value)


def checked_name(value: str) -> str:
    """``value`` if it is a name, else ValueError with the rule's message: the validator of the
    pydantic types that carry names (crossview.wire, the server's request schemas)."""
    error = _name_verdict(value)
    if error is not None:
        raise ValueError(error)
    return value


def checked_metric_name(value: str) -> str:
    """``value`` if it is a metric name, else ValueError with the rule's message."""
    error = _metric_name_verdict(value)
    if error is not None:
        raise ValueError(error)
    return value
