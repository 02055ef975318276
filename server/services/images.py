"""Uploaded images and masks, checked by content before they are decoded.

The type comes from the bytes (PNG or JPEG signature), never from the file name, and the size
from the header, so a decompression bomb (a small PNG of a huge image) is refused before any
pixel is allocated.

What is stored is the image and nothing else (issue 20; docs/security/names.md,
:func:`stored_image`): a PNG is re-encoded from its decoded pixels (lossless, so the pixels
every reader gets are the upload's, while trailing bytes, text chunks and any other chunk the
uploader chose are gone); a JPEG is kept as uploaded, since re-encoding it would change its
pixels, but only up to the end-of-image marker its segments lead to (:func:`jpeg_end`), and one
that never reaches that marker (truncated) is refused.
"""
from __future__ import annotations

import re
import struct
from dataclasses import dataclass

import numpy as np

from crossview.server.core.domain import Invalid
from crossview.masks.pixels import subject_pixels

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SIGNATURE = b"\xff\xd8\xff"
# JPEG start-of-frame markers (baseline, progressive, ...), not DHT/JPG/DAC (c4, c8, cc).
SOF_MARKERS = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
PLAIN_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._ -]{0,254}$")


@dataclass(frozen=True)
class ImageHeader:
    media_type: str   # image/png | image/jpeg
    width: int
    height: int


def check_file_name(name: str | None, what: str) -> str:
    """A client's file name, refused unless it is one plain name (no folder, no '..', no dot file).

    Names are only ever read (format detection), never used as paths; refusing the rest keeps it so.
    """
    if name is None or name == "":
        return ""
    if "/" in name or "\\" in name or name in (".", "..") or not PLAIN_NAME.match(name) or ".." in name:
        raise Invalid(f"{what}: file name {name!r} is not a plain file name (no folders, no '..')")
    return name


def sniff(data: bytes, what: str) -> ImageHeader:
    """PNG or JPEG header of ``data``; Invalid naming ``what`` otherwise."""
    if data.startswith(PNG_SIGNATURE):
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise Invalid(f"{what}: truncated PNG (no IHDR chunk)")
        width, height = struct.unpack(">II", data[16:24])
        return ImageHeader("image/png", width, height)
    if data.startswith(JPEG_SIGNATURE):
        i = 2
        while i + 9 < len(data):
            if data[i] != 0xFF:
                break
            marker = data[i + 1]
            if marker == 0xFF:
                i += 1
                continue
            length = struct.unpack(">H", data[i + 2:i + 4])[0]
            if marker in SOF_MARKERS:
                height, width = struct.unpack(">HH", data[i + 5:i + 9])
                return ImageHeader("image/jpeg", width, height)
            i += 2 + length
        raise Invalid(f"{what}: JPEG without a frame header")
    raise Invalid(f"{what}: not a PNG or JPEG image (checked by content, not by name)")


def jpeg_end(data: bytes, what: str) -> int:
    """Where the JPEG in ``data`` ends: just past the end-of-image marker (FFD9) that its
    segments lead to (each segment skipped by its length, each scan's entropy-coded data up to
    the next marker that is not a restart or a stuffed 0xFF). Invalid when there is none."""
    truncated = Invalid(f"{what}: truncated JPEG (no end-of-image marker)")
    n, i = len(data), 2  # past SOI
    while True:
        if i >= n:
            raise truncated
        if data[i] != 0xFF:
            raise Invalid(f"{what}: corrupt JPEG (no marker at byte {i})")
        while i < n and data[i] == 0xFF:  # fill bytes before a marker
            i += 1
        if i >= n:
            raise truncated
        marker = data[i]
        i += 1
        if marker == 0xD9:  # EOI
            return i
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # TEM, RSTn: no length
            continue
        if i + 2 > n:
            raise truncated
        length = struct.unpack(">H", data[i:i + 2])[0]
        if length < 2:
            raise Invalid(f"{what}: corrupt JPEG (segment of length {length} at byte {i})")
        i += length
        if marker == 0xDA:  # SOS: entropy-coded data follows, up to the next real marker
            while True:
                j = data.find(b"\xff", i)
                if j < 0 or j + 1 >= n:
                    raise truncated
                following = data[j + 1]
                if following == 0x00 or 0xD0 <= following <= 0xD7:
                    i = j + 2
                elif following == 0xFF:
                    i = j + 1
                else:
                    i = j
                    break


def stored_image(data: bytes, header: ImageHeader, rgb: np.ndarray, what: str) -> bytes:
    """The bytes the server keeps for an uploaded image (``decode_image``'s header and pixels):
    a PNG re-encoded from its pixels, a JPEG up to its end-of-image marker."""
    if header.media_type == "image/png":
        return encode_png(np.ascontiguousarray(rgb[:, :, ::-1]))
    return data[:jpeg_end(data, what)]


def check_pixels(header: ImageHeader, limit: int, what: str) -> None:
    if header.width <= 0 or header.height <= 0:
        raise Invalid(f"{what}: image has no pixels ({header.width}x{header.height})")
    if header.width * header.height > limit:
        raise Invalid(f"{what}: image is {header.width}x{header.height} = {header.width * header.height} pixels, "
                      f"over the limit of {limit} (CROSSVIEW_MAX_IMAGE_PIXELS)")


def decode_image(data: bytes, limit: int, what: str, fits=None) -> tuple[ImageHeader, np.ndarray]:
    """(header, RGB uint8 (H, W, 3)) of a PNG or JPEG, after the content and pixel checks and
    ``fits(header)`` (the caller's size check: it raises Invalid), all before any pixel is decoded."""
    import cv2

    header = sniff(data, what)
    check_pixels(header, limit, what)
    if fits is not None:
        fits(header)
    if header.media_type == "image/jpeg":
        data = data[:jpeg_end(data, what)]  # a truncated JPEG is refused, not decoded grey
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None or bgr.shape[:2] != (header.height, header.width):
        raise Invalid(f"{what}: unreadable {header.media_type} image")
    return header, bgr[:, :, ::-1]


def mask_header(data: bytes, limit: int, what: str) -> ImageHeader:
    """A PNG mask's size from its IHDR chunk (the file's first 24 bytes), checked against the
    pixel limit; nothing is decoded."""
    if data.startswith(JPEG_SIGNATURE):
        raise Invalid(f"{what}: a mask must be a PNG (JPEG compression changes its edges)")
    header = sniff(data, what)
    check_pixels(header, limit, what)
    return header


def decode_mask(data: bytes, limit: int, what: str) -> np.ndarray:
    """bool (H, W) of a PNG mask (crossview.masks.pixels: nonzero colour where not transparent)."""
    import cv2

    header = mask_header(data, limit, what)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.shape[:2] != (header.height, header.width):
        raise Invalid(f"{what}: unreadable PNG")
    return subject_pixels(image)


def encode_png(array: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(array))
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 array
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def encode_mask_png(mask: np.ndarray) -> bytes:
    return encode_png(mask.astype(np.uint8) * 255)


def thumbnail_jpeg(rgb: np.ndarray, longer_side: int) -> bytes:
    import cv2

    h, w = rgb.shape[:2]
    scale = min(1.0, longer_side / max(h, w))
    small = cv2.resize(rgb, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(small[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, 80])
    if not ok:  # pragma: no cover
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()
