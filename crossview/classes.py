"""The subject classes of a rig (issue 25, several classes at once).

A rig has one subject class by default: its masks say subject or not (0 / nonzero), exactly as
before classes existed. A rig whose rig.json names ``"classes": ["monkey-a", "monkey-b"]`` has
K = len(classes) subject classes; each of its masks is then a *class map*: one 8-bit channel
whose value at a pixel is the class id there, 0 background and k in 1..K the k-th class of the
list. Any other value is refused, naming the file and the value (a 0/255 binary mask in a rig of
two classes does not say which class its subject is).

Ignored pixels stay where they were: ``<frame>.ignore.png`` beside the mask, never a value in
the class map.

Class names follow crossview.names (they name files of exports and keys of metrics); at most
:data:`MAX_CLASSES`, distinct, and none is a void name (``void``/``ignore``, which mean ignored
pixels) or ``background`` (class id 0 is that).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from crossview.errors import CalibrationError, RigFormatError
from crossview.names import NAME_RULE, name_problem

# A bound where the list is parsed: the network's output has K + 1 channels and every bound and
# metric runs per class, so K is small by design.
MAX_CLASSES = 8
RESERVED = ("background", "void", "ignore")
# The one class of a rig that names none: the name its metrics and exports use.
DEFAULT_CLASS = "subject"


def check_classes(value: object, source: str | None = None) -> tuple[str, ...]:
    """The class names of a rig.json's ``classes`` (None or absent: one class, returned as ())."""
    if value is None:
        return ()
    if not isinstance(value, list) or not value:
        raise CalibrationError(None, "classes", "expected a non-empty list of class names", source)
    if len(value) > MAX_CLASSES:
        raise CalibrationError(None, "classes", f"{len(value)} classes; at most {MAX_CLASSES}", source)
    seen: set[str] = set()
    for i, name in enumerate(value):
        problem = name_problem(name) if isinstance(name, str) else "not a string"
        if problem is not None:
            raise CalibrationError(None, f"classes[{i}]", f"not a name ({problem}); {NAME_RULE}", source)
        if name.lower() in RESERVED:
            raise CalibrationError(None, f"classes[{i}]", f"{name!r} is reserved (class 0 is the background; "
                                   "void/ignore name ignored pixels)", source)
        if name in seen:
            raise CalibrationError(None, f"classes[{i}]", f"duplicate class {name!r}", source)
        seen.add(name)
    return tuple(value)


def class_names(classes: tuple[str, ...]) -> tuple[str, ...]:
    """The names of a rig's subject classes, in class-id order (id 1 first): its own, or
    (``subject``,) for a rig of one class."""
    return tuple(classes) or (DEFAULT_CLASS,)


def class_map_from_gray(gray: np.ndarray, classes: tuple[str, ...], path: str | Path) -> np.ndarray:
    """uint8 (H, W) class ids of a class-map mask image read from ``path`` (a rig with classes).

    Refused (RigFormatError naming the file) when a value is not 0..K."""
    gray = np.asarray(gray)
    if gray.dtype != np.uint8 or gray.ndim != 2:
        raise RigFormatError(f"{path}: a class map is one 8-bit channel, got {gray.dtype} {gray.shape}")
    k = len(classes)
    top = int(gray.max(initial=0))
    if top > k:
        bad = int(gray[gray > k][0])
        raise RigFormatError(f"{path}: value {bad} is not a class id (0 background, 1..{k}: "
                             f"{', '.join(classes)})")
    return gray


# Each class's colour, class id 1 first, wherever classes are shown: the recording's annotation
# context, the rig page's overlays and legend, the editor (the web receives them from the API,
# never a copy of this list). Distinct on a photo and to most colour-blind readers (Sasha
# Trubetskoy's list of 20 distinct colours, its first MAX_CLASSES); background (0) is none.
CLASS_COLORS = ("#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4", "#f032e6", "#bfef45")
assert len(CLASS_COLORS) >= MAX_CLASSES


def class_color(class_id: int) -> tuple[int, int, int]:
    """The (r, g, b) of class ``class_id`` (1..MAX_CLASSES)."""
    text = CLASS_COLORS[class_id - 1]
    return int(text[1:3], 16), int(text[3:5], 16), int(text[5:7], 16)
