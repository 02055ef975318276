"""COCO instance annotations (what CVAT and Label Studio export) as per-view masks.

Each COCO image is mapped to a camera and frame by its ``file_name``: its last two parts,
``<camera>/<frame>.<ext>`` (the rig folder's layout). Every annotation of an image is added to
its mask: RLE (compressed string or uncompressed counts, column-major as in pycocotools) or
polygons (filled).

Parsing matches every image to a camera and frame and checks its annotations' shapes, but
allocates no mask: the caller matches the images to the rig first, then decodes them one at a
time with :func:`coco_mask` (docs/security/memory.md). Before the JSON is parsed at all, what
parsing it would cost is estimated from its count of objects, arrays and values and bounded.
"""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from crossview.formats.coco_rle import counts_to_mask, string_to_counts
from crossview.names import FRAME_NAME_RULE, name_error, parse_frame_name, shown

from server.core.domain import Invalid

MAX_FILE_NAME = 65536  # characters; past it a file_name is refused unread


# At most what json.loads makes of one token (CPython, 64-bit): an object with its keys table, a
# list, any other value (a float, or a str's header) with its slot in its container; and the
# document decoded to str, with the strings' contents copied out of it.
OBJECT_BYTES, ARRAY_BYTES, VALUE_BYTES, TEXT_COPIES = 232, 64, 48, 2


@dataclass(frozen=True)
class CocoImage:
    """A COCO image mapped to its camera and frame, with its annotations, not decoded yet."""

    file_name: str
    camera: str
    frame: int
    height: int
    width: int
    annotations: tuple  # (where, segmentation) per annotation, in file order


def rle_to_mask(rle: dict, height: int, width: int, what: str) -> np.ndarray:
    size = rle.get("size")
    if not (isinstance(size, list) and len(size) == 2 and size == [height, width]):
        raise Invalid(f"{what}: RLE size {size!r} is not the image's [height, width] = [{height}, {width}]")
    counts = rle.get("counts")
    try:
        runs = string_to_counts(counts) if isinstance(counts, str) else [int(c) for c in counts]
    except (TypeError, ValueError) as exc:
        raise Invalid(f"{what}: bad RLE counts ({exc})") from None
    if any(r < 0 for r in runs) or sum(runs) != height * width:
        raise Invalid(f"{what}: RLE counts cover {sum(runs)} pixels, the image has {height * width}")
    return counts_to_mask(runs, height, width)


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


def check_parse_cost(data: bytes, what: str, limit: int) -> None:
    """Refuse JSON whose parsed form could take more than ``limit`` bytes, before parsing it:
    10 million ``{}`` (29 MiB) parse into 750 MiB of dicts."""
    objects, arrays = data.count(b"{"), data.count(b"[")
    values = data.count(b",") + data.count(b":")
    cost = objects * OBJECT_BYTES + arrays * ARRAY_BYTES + values * VALUE_BYTES + TEXT_COPIES * len(data)
    if cost > limit:
        raise Invalid(f"{what}: parsing this JSON would take about {cost // 2**20} MiB ({objects} objects, "
                      f"{arrays} arrays, {values} values), over the limit of {limit} bytes "
                      f"(CROSSVIEW_MAX_COCO_PARSE_BYTES)")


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


def parse_coco(data: bytes, what: str, max_pixels: int, max_parse_bytes: int) -> list[CocoImage]:
    """The file's images with their annotations, checked but not decoded (no mask is allocated)."""
    check_parse_cost(data, what, max_parse_bytes)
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
        images[image["id"]] = (name, camera, frame, height, width, [])
    for k, ann in enumerate(doc["annotations"]):
        where = f"{what}: annotations[{k}]"
        if not isinstance(ann, dict) or ann.get("image_id") not in images:
            raise Invalid(f"{where}: image_id {ann.get('image_id') if isinstance(ann, dict) else None!r} "
                          f"names no image of the file")
        seg = ann.get("segmentation")
        if not isinstance(seg, (dict, list)):
            raise Invalid(f"{where}: segmentation must be RLE (an object) or polygons (a list)")
        images[ann["image_id"]][5].append((where, seg))
    return [CocoImage(name, camera, frame, height, width, tuple(annotations))
            for name, camera, frame, height, width, annotations in images.values()]


def coco_mask(image: CocoImage) -> np.ndarray:
    """bool (H, W): every annotation of the image added, decoded now (one image at a time)."""
    mask = np.zeros((image.height, image.width), dtype=bool)
    for where, seg in image.annotations:
        if isinstance(seg, dict):
            mask |= rle_to_mask(seg, image.height, image.width, where)
        else:
            mask |= polygons_to_mask(seg, image.height, image.width, where)
    return mask
