"""One door to every mask export: the format detected from the content, read by its reader.

A reader has the signature ``read(data: bytes, what: str, *, max_pixels: int, max_parse_bytes:
int) -> list[LabeledImage]``: ``what`` names the file in its errors (``files[0] (a.json)``,
``masks/instances_default.json``), ``max_pixels`` bounds each image's width x height and
``max_parse_bytes`` what parsing the file may take (docs/security/memory.md). It checks every
field and decodes nothing.
"""
from __future__ import annotations

from typing import Callable

from crossview.errors import MaskFormatError
from crossview.masks.coco import read_coco
from crossview.masks.cvat import read_cvat
from crossview.masks.labelstudio import read_labelstudio
from crossview.masks.types import LabeledImage

Reader = Callable[..., list[LabeledImage]]

# Format name -> reader, each with the signature above: COCO, CVAT for images XML 1.1, Label
# Studio's JSON export (tasks with annotations).
FORMAT_READERS: dict[str, Reader] = {
    "coco": read_coco,
    "cvat": read_cvat,
    "labelstudio": read_labelstudio,
}

# The suffixes of files a mask folder may hold that are exports (not mask images).
EXPORT_SUFFIXES = (".json", ".xml")


def detect_format(data: bytes, filename: str = "") -> str | None:
    """The export format of ``data`` from its first bytes (never its name): a JSON object is
    COCO, a JSON list Label Studio's tasks, XML CVAT's; None for anything else (a mask image)."""
    head = data[:1024].lstrip(b"\xef\xbb\xbf \t\r\n")
    if head[:1] == b"{":
        return "coco"
    if head[:1] == b"[":
        return "labelstudio"
    if head[:1] == b"<":
        return "cvat"
    return None


def is_export(data: bytes) -> bool:
    return detect_format(data) is not None


def read_export(data: bytes, filename: str, *, max_pixels: int, max_parse_bytes: int) -> list[LabeledImage]:
    """The LabeledImage records of one export file, by the reader of its detected format.

    ``filename`` names the file in errors. A JSON format without its reader registered is read
    as COCO, so that the refusal says what COCO needs."""
    name = detect_format(data, filename)
    if name is None:
        raise MaskFormatError(f"{filename}: not a mask export (COCO JSON{', ' if len(FORMAT_READERS) > 1 else ''}"
                              f"{', '.join(n for n in FORMAT_READERS if n != 'coco')}): it starts with "
                              f"{data[:8]!r}")
    reader = FORMAT_READERS.get(name)
    if reader is None:
        if name == "labelstudio":
            reader = read_coco
        else:
            raise MaskFormatError(f"{filename}: a {name} export, which this crossview does not read (formats: "
                                  f"{', '.join(FORMAT_READERS)})")
    try:
        return reader(data, filename, max_pixels=max_pixels, max_parse_bytes=max_parse_bytes)
    except MaskFormatError:
        raise
    except ValueError as exc:  # the CVAT and Label Studio readers' refusals name the file and element
        raise MaskFormatError(str(exc)) from None
