"""Errors raised by crossview, each naming what was wrong and where."""
from __future__ import annotations


class CrossviewError(ValueError):
    """Base class: bad input to the library."""


class CalibrationError(CrossviewError):
    """A camera calibration is invalid.

    ``camera`` names the camera (or ``None`` when the file has no camera names), ``field`` the
    offending field (``"K"``, ``"R"``, ``"t"``, ``"dist"``, ``"width"``, ...), and ``source`` the
    file it came from, when known. The message always contains all three.
    """

    def __init__(self, camera: str | None, field: str, problem: str, source: str | None = None):
        self.camera = camera
        self.field = field
        self.problem = problem
        self.source = source
        where = f"camera {camera!r}" if camera is not None else "calibration"
        origin = f" in {source}" if source else ""
        super().__init__(f"{where}{origin}: field {field!r}: {problem}")


class RigFormatError(CrossviewError):
    """A rig folder or calibration file is malformed (missing file, unparsable text, ...)."""


class UsageError(ValueError):
    """The command line itself is wrong: a flag's value out of range, flags that do not go
    together. ``crossview`` prints it as ``crossview CMD: error: ...`` and exits 2, as argparse
    does for what it checks (docs/service.md "Command-line conventions")."""


class MaskFormatError(CrossviewError):
    """A mask export (COCO, CVAT, Label Studio, a PNG folder) is malformed or cannot be mapped to
    the rig; the message names the file and the field (``annotations[3].image_id: ...``). The
    server answers it 422 as it is."""
