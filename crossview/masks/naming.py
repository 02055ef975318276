"""An export's file name -> (camera, frame) of the rig.

Labeling tools name images after what they were given, so the camera and the frame are read from
the path's last two parts, whatever folders lead to them (a CVAT task folder, an export's root):

- ``<camera>/<frame>.<ext>``: the rig folder's layout (``cam00/000012.png``);
- ``<camera>/frame_<frame>.<ext>``, ``frame_`` in any case: CVAT's video frames
  (``cam00/frame_000012.PNG``, ``task_3/cam00/frame_000012.png``);
- a user's pattern instead (``--name-pattern`` / the ``name_pattern`` field, :class:`NamePattern`):
  ``{camera}`` and ``{frame}`` each once, everything else literal (``{camera}_frame_{frame}.jpg``,
  ``{camera}/img{frame}.png``), matched against the path's last parts, case-insensitively.

The camera is a name by crossview.names' rule and the frame a frame name (1 to 10 ASCII digits,
at most 2**31 - 1) in every case: a path is only read, never opened. A refusal is a
MaskFormatError naming the file and why.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from crossview.errors import MaskFormatError
from crossview.names import FRAME_NAME_RULE, MAX_FRAME_DIGITS, MAX_NAME_LENGTH, name_error, parse_frame_name, shown

LAYOUT = "<camera>/<frame>.<ext>"
MAX_PATTERN = 200  # characters of a --name-pattern
CVAT_FRAME_PREFIX = "frame_"
_PLACEHOLDER = re.compile(r"\{(camera|frame)\}")
# Only what could be a name: the names rule itself is asked afterwards (it also refuses "..").
_CAMERA = rf"(?P<camera>[A-Za-z0-9][A-Za-z0-9._-]{{0,{MAX_NAME_LENGTH - 1}}})"
_FRAME = rf"(?P<frame>[0-9]{{1,{MAX_FRAME_DIGITS}}})"


@dataclass(frozen=True)
class NamePattern:
    """A user's ``{camera}``/``{frame}`` pattern, compiled: every other character is literal
    (escaped), the placeholders match only what the names rule can accept, and the pattern is
    bounded (:data:`MAX_PATTERN` characters), so no input makes it slow."""

    text: str
    regex: re.Pattern
    parts: int  # how many trailing path parts it matches

    @classmethod
    def compile(cls, text: str, field: str = "--name-pattern") -> "NamePattern":
        if not isinstance(text, str) or not 0 < len(text) <= MAX_PATTERN:
            raise MaskFormatError(f"{field}: a pattern is 1 to {MAX_PATTERN} characters")
        if text.count("{camera}") != 1 or text.count("{frame}") != 1:
            raise MaskFormatError(f"{field}: {shown(text)!r} needs {{camera}} and {{frame}}, each once "
                                  f"(e.g. '{{camera}}/frame_{{frame}}.png')")
        literal = _PLACEHOLDER.sub("", text)
        if "{" in literal or "}" in literal:
            raise MaskFormatError(f"{field}: {shown(text)!r}: only {{camera}} and {{frame}} are placeholders")
        if "\\" in text or text.startswith("/") or any(c < " " for c in text):
            raise MaskFormatError(f"{field}: {shown(text)!r} is not a relative path pattern (use '/' between "
                                  f"folders)")
        pieces = []
        for piece in re.split(r"(\{camera\}|\{frame\})", text):
            pieces.append(_CAMERA if piece == "{camera}" else _FRAME if piece == "{frame}" else re.escape(piece))
        regex = re.compile("".join(pieces), re.IGNORECASE | re.ASCII)
        return cls(text, regex, text.count("/") + 1)


def _parts(file_name: str) -> list[str]:
    return file_name.replace("\\", "/").split("/")


def view_of(file_name: object, where: str, pattern: NamePattern | None = None,
            field: str = "file_name") -> tuple[str, int]:
    """(camera, frame) that ``file_name`` names, by ``pattern`` when given, else by the built-in
    layouts; MaskFormatError ``"<where>: <field> '...' ..."`` otherwise."""
    if not isinstance(file_name, str):
        raise MaskFormatError(f"{where}: {field} {shown(str(file_name))!r} is not {LAYOUT}")
    parts = _parts(file_name)
    if pattern is not None:
        tail = "/".join(parts[-pattern.parts:])
        match = pattern.regex.fullmatch(tail) if len(parts) >= pattern.parts and ".." not in parts else None
        if match is None:
            raise MaskFormatError(f"{where}: {field} {shown(file_name)!r} does not match the name pattern "
                                  f"{pattern.text!r}")
        camera, stem = match["camera"], match["frame"]
    else:
        stem, dot, extension = parts[-1].rpartition(".")
        if len(parts) < 2 or ".." in parts or not dot or not (extension.isascii() and extension.isalnum()):
            raise MaskFormatError(f"{where}: {field} {shown(file_name)!r} is not {LAYOUT}")
        camera = parts[-2]
        if stem[:len(CVAT_FRAME_PREFIX)].lower() == CVAT_FRAME_PREFIX:
            stem = stem[len(CVAT_FRAME_PREFIX):]
    camera_error = name_error(camera)
    if camera_error is not None:
        raise MaskFormatError(f"{where}: {field} {shown(file_name)!r}: camera {camera_error}")
    frame = parse_frame_name(stem)
    if frame is None:
        raise MaskFormatError(f"{where}: {field} {shown(file_name)!r}: frame {shown(stem)!r} is not a frame name "
                              f"({FRAME_NAME_RULE})")
    return camera, frame
