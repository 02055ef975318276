"""What the CVAT and Label Studio readers share: sizes checked before anything is parsed or
allocated, and the budget of decoded bitmap pixels (issue 22).

A brush or CVAT mask RLE of a few bytes can describe a whole image, so the readers count the
bitmaps they keep: each image at most ``max_pixels``, all bitmaps of one file together at most
``max_decoded_pixels`` (default: ``max_parse_bytes``, a byte per kept pixel, as much memory as
the file itself may take; at least one image). A bitmap is kept to its shape's box. Every number
is checked where it is parsed.
"""
from __future__ import annotations

import math

MAX_SIDE = 1 << 16  # an image side, in pixels
MAX_CATEGORY = 200  # characters of a category (label) name
MAX_POINTS = 100_000  # vertices of one polygon


class Budget:
    """Decoded pixels left for one file's bitmaps."""

    def __init__(self, what: str, max_pixels: int, max_parse_bytes: int, max_decoded_pixels: int | None):
        self.what = what
        self.max_pixels = int(max_pixels)
        default = max(int(max_parse_bytes), int(max_pixels))
        self.total = int(max_decoded_pixels if max_decoded_pixels is not None else default)
        self.left = self.total

    def take(self, pixels: int, where: str) -> None:
        """Count ``pixels`` about to be decoded at ``where`` (which names the file), or refuse."""
        if pixels > self.left:
            raise ValueError(f"{where}: the file's masks decode to more than the {self.total} pixels a file may "
                             "hold; split the export")
        self.left -= pixels


def check_size(data: bytes, what: str, max_parse_bytes: int) -> None:
    if not isinstance(data, (bytes, bytearray)):
        raise TypeError(f"{what}: expected bytes")
    if len(data) > max_parse_bytes:
        raise ValueError(f"{what}: {len(data)} bytes, at most {max_parse_bytes} are read")


def image_side(value: object, where: str, field: str) -> int:
    """An image (or box) side: an integer 1..65536, from an int or its decimal text."""
    side = integer(value, where, field, 1, MAX_SIDE)
    return side


def integer(value: object, where: str, field: str, low: int, high: int) -> int:
    """An integer in [low, high] from an int or a short decimal text (never a float or a bool)."""
    if isinstance(value, str):
        text = value.strip()
        if not (0 < len(text) <= 12 and (text.isdigit() or (text[0] == "-" and text[1:].isdigit()))):
            raise ValueError(f"{where}: {field}: expected an integer, got {value[:40]!r}")
        value = int(text)
    if type(value) is not int:
        raise ValueError(f"{where}: {field}: expected an integer, got {str(value)[:40]!r}")
    if not low <= value <= high:
        raise ValueError(f"{where}: {field}: {value} is outside [{low}, {high}]")
    return value


def number(value: object, where: str, field: str, low: float, high: float) -> float:
    """A finite float in [low, high] from an int, a float or a short decimal text."""
    if isinstance(value, str):
        text = value.strip()
        if not 0 < len(text) <= 32:
            raise ValueError(f"{where}: {field}: expected a number, got {value[:40]!r}")
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"{where}: {field}: expected a number, got {value[:40]!r}") from None
    elif type(value) in (int, float):
        if type(value) is int and abs(value) > 1 << 53:
            raise ValueError(f"{where}: {field}: {str(value)[:40]} is outside [{low}, {high}]")
        value = float(value)
    else:
        raise ValueError(f"{where}: {field}: expected a number, got {str(value)[:40]!r}")
    if not math.isfinite(value) or not low <= value <= high:
        raise ValueError(f"{where}: {field}: {value} is outside [{low}, {high}]")
    return value


def category(value: object, where: str, field: str = "label") -> str:
    """A category name as the tool spells it: 1..200 printable characters."""
    if not isinstance(value, str) or not value.strip() or len(value) > MAX_CATEGORY or not value.isprintable():
        raise ValueError(f"{where}: {field}: expected a label name of 1 to {MAX_CATEGORY} printable characters, "
                         f"got {str(value)[:40]!r}")
    return value


def image_pixels(height: int, width: int, max_pixels: int, where: str) -> None:
    if height * width > max_pixels:
        raise ValueError(f"{where}: {width}x{height} is {height * width} pixels, at most {max_pixels}")
