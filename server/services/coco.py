"""COCO instance annotations (what CVAT and Label Studio export) as per-view masks.

Each COCO image is mapped to a camera and frame by its ``file_name``: its last two parts,
``<camera>/<frame>.<ext>`` (the rig folder's layout). Every annotation of an image is added to
its mask: RLE (compressed string or uncompressed counts, column-major as in pycocotools) or
polygons (filled).
"""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from crossview.names import FRAME_NAME_RULE, name_error, parse_frame_name, shown

from server.core.domain import Invalid

MAX_FILE_NAME = 65536  # characters; past it a file_name is refused unread


@dataclass(frozen=True)
class CocoMask:
    file_name: str
    camera: str
    frame: int
    mask: np.ndarray  # bool (H, W)


def _decode_rle_string(counts: str) -> list[int]:
    """pycocotools' compressed RLE: 5-bit groups, a continuation bit, deltas from 2 counts back."""
    values: list[int] = []
    i = 0
    while i < len(counts):
        x, k, more = 0, 0, True
        while more:
            c = ord(counts[i]) - 48
            if c < 0 or c > 63:
                raise ValueError(f"bad RLE character {counts[i]!r}")
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            i += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
            if more and i >= len(counts):
                raise ValueError("truncated RLE string")
        if len(values) > 2:
            x += values[-2]
        values.append(x)
    return values


def rle_to_mask(rle: dict, height: int, width: int, what: str) -> np.ndarray:
    size = rle.get("size")
    if not (isinstance(size, list) and len(size) == 2 and size == [height, width]):
        raise Invalid(f"{what}: RLE size {size!r} is not the image's [height, width] = [{height}, {width}]")
    counts = rle.get("counts")
    try:
        runs = _decode_rle_string(counts) if isinstance(counts, str) else [int(c) for c in counts]
    except (TypeError, ValueError) as exc:
        raise Invalid(f"{what}: bad RLE counts ({exc})") from None
    if any(r < 0 for r in runs) or sum(runs) != height * width:
        raise Invalid(f"{what}: RLE counts cover {sum(runs)} pixels, the image has {height * width}")
    flat = np.zeros(height * width, dtype=bool)
    position, value = 0, False
    for run in runs:
        if value:
            flat[position:position + run] = True
        position += run
        value = not value
    return flat.reshape(width, height).T  # column-major


def polygons_to_mask(polygons: list, height: int, width: int, what: str) -> np.ndarray:
    import cv2

    canvas = np.zeros((height, width), np.uint8)
    for k, poly in enumerate(polygons):
        try:
            points = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
        except (TypeError, ValueError):
            raise Invalid(f"{what}: polygon {k} is not a flat list of x, y numbers") from None
        if len(points) < 3 or not np.all(np.isfinite(points)):
            raise Invalid(f"{what}: polygon {k} needs at least 3 finite points")
        cv2.fillPoly(canvas, [np.round(points).astype(np.int32)], 1)
    return canvas > 0


def camera_frame_of(file_name: object, where: str) -> tuple[str, int]:
    """The camera and frame a COCO image's ``file_name`` names: its last two parts,
    ``<camera>/<frame>.<ext>``, a camera name and a frame name by the library's rule
    (crossview.names); Invalid naming the file_name otherwise."""
    if not isinstance(file_name, str) or len(file_name) > MAX_FILE_NAME:
        raise Invalid(f"{where}: file_name {shown(str(file_name))!r} is not <camera>/<frame>.<ext>")
    layout = Invalid(f"{where}: file_name {shown(file_name)!r} is not <camera>/<frame>.<ext>")
    parts = file_name.replace("\\", "/").split("/")
    stem, dot, extension = parts[-1].rpartition(".")
    if len(parts) < 2 or ".." in parts or not dot or not (extension.isascii() and extension.isalnum()):
        raise layout
    camera_error = name_error(parts[-2])
    if camera_error is not None:
        raise Invalid(f"{where}: file_name {shown(file_name)!r}: camera {camera_error}")
    frame = parse_frame_name(stem)
    if frame is None:
        raise Invalid(f"{where}: file_name {shown(file_name)!r}: frame {shown(stem)!r} is not a frame name "
                      f"({FRAME_NAME_RULE})")
    return parts[-2], frame


def parse_coco(data: bytes, what: str, max_pixels: int) -> list[CocoMask]:
    try:
        doc = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise Invalid(f"{what}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("images"), list) \
            or not isinstance(doc.get("annotations"), list):
        raise Invalid(f"{what}: not COCO JSON (needs 'images' and 'annotations' lists)")
    images = {}
    for k, image in enumerate(doc["images"]):
        where = f"{what}: images[{k}]"
        if not isinstance(image, dict) or not {"id", "file_name", "width", "height"} <= set(image):
            raise Invalid(f"{where}: needs id, file_name, width and height")
        name = image["file_name"]
        camera, frame = camera_frame_of(name, where)
        width, height = image["width"], image["height"]
        if not (isinstance(width, int) and isinstance(height, int) and width > 0 and height > 0):
            raise Invalid(f"{where}: width and height must be positive integers")
        if width * height > max_pixels:
            raise Invalid(f"{where}: {width}x{height} is over the limit of {max_pixels} pixels "
                          f"(CROSSVIEW_MAX_IMAGE_PIXELS)")
        images[image["id"]] = (name, camera, frame, height, width,
                               np.zeros((height, width), dtype=bool))
    for k, ann in enumerate(doc["annotations"]):
        where = f"{what}: annotations[{k}]"
        if not isinstance(ann, dict) or ann.get("image_id") not in images:
            raise Invalid(f"{where}: image_id {ann.get('image_id') if isinstance(ann, dict) else None!r} "
                          f"names no image of the file")
        name, _, _, height, width, mask = images[ann["image_id"]]
        seg = ann.get("segmentation")
        if isinstance(seg, dict):
            mask |= rle_to_mask(seg, height, width, where)
        elif isinstance(seg, list):
            mask |= polygons_to_mask(seg, height, width, where)
        else:
            raise Invalid(f"{where}: segmentation must be RLE (an object) or polygons (a list)")
    return [CocoMask(name, camera, frame, mask) for name, camera, frame, _, _, mask in images.values()]
